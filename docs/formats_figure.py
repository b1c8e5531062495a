"""Make docs/figures/formats_ovito.png: a run of the Table 1 drum, rendered by OVITO from the
files `granchaos export` writes.

    pip install -e '.[viz]'                      # OVITO's Python module
    apt-get install libvulkan1 mesa-vulkan-drivers   # OVITO renders through Vulkan (CPU driver)
    python docs/formats_figure.py [WORKDIR]

Runs the commands of docs/formats.md (settle -> LAMMPS data file -> run with an H5MD trajectory ->
export to extended XYZ), then renders the last frame: mobile disks coloured by log10 of their
share w_i of the Lyapunov vector, walls grey.  About 2 minutes on one core.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "figures" / "formats_ovito.png"


def sh(*args: str, cwd: Path) -> None:
    print("$", " ".join(args), flush=True)
    subprocess.run(args, cwd=cwd, check=True)


def make_files(work: Path) -> Path:
    if (work / "traj.xyz").exists():
        return work / "traj.xyz"
    g = [sys.executable, "-m", "granchaos.cli"]
    if not (work / "pile.data").exists():
        sh(*g, "settle", "--seed", "1", "--lammps-data", "pile.data", "--quiet", cwd=work)
    sh(*g, "run", "--from-lammps-data", "pile.data", "--duration", "2", "--trajectory",
       "traj.h5md", "--every", "0.5", "--out", "run.h5", "--quiet", "--force", cwd=work)
    sh(*g, "export", "traj.h5md", "--format", "xyz", "--out", "traj.xyz", "--force", cwd=work)
    return work / "traj.xyz"


def render(xyz: Path, out: Path) -> None:
    from ovito.io import import_file
    from ovito.modifiers import ColorCodingModifier, ComputePropertyModifier
    from ovito.vis import OpenGLRenderer, TextLabelOverlay, Viewport, ColorLegendOverlay

    pipe = import_file(str(xyz))
    pipe.modifiers.append(ComputePropertyModifier(
        output_property="log10 w",
        expressions=["log10(max(lyapunov_weight, 1e-7))"]))
    coding = ColorCodingModifier(property="log10 w", start_value=-7, end_value=-1,
                                 gradient=ColorCodingModifier.Viridis())
    pipe.modifiers.append(coding)

    def grey_walls(frame, data):  # walls (type "wall") grey
        types = data.particles.particle_types
        wall = types.type_by_name("wall").id
        colors = data.particles_.colors_
        colors[types[...] == wall] = (0.6, 0.6, 0.6)

    pipe.modifiers.append(grey_walls)
    pipe.add_to_scene()
    last = pipe.source.num_frames - 1
    data = pipe.compute(last)
    vp = Viewport(type=Viewport.Type.Top)
    vp.zoom_all()
    from ovito.qt_compat import QtCore

    pipe.source.data.cell.vis.enabled = False
    vp.overlays.append(ColorLegendOverlay(
        modifier=coding, title="log10 w_i", orientation=QtCore.Qt.Orientation.Vertical,
        alignment=QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignTop,
        font_size=0.12, label_size=1.0, legend_size=0.35, format_string="%.0f"))
    vp.overlays.append(TextLabelOverlay(
        text=f"Table 1 drum, t = {data.attributes['Time']:.2f} s; granchaos -> xyz -> OVITO",
        font_size=0.028, text_color=(0, 0, 0),
        alignment=QtCore.Qt.AlignmentFlag.AlignLeft | QtCore.Qt.AlignmentFlag.AlignBottom))
    out.parent.mkdir(parents=True, exist_ok=True)
    vp.render_image(size=(600, 600), filename=str(out), frame=last, renderer=OpenGLRenderer(),
                    background=(1, 1, 1))
    print(f"wrote {out} ({out.stat().st_size // 1024} KB)")


def main() -> None:
    work = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="formats_"))
    work.mkdir(parents=True, exist_ok=True)
    render(make_files(work), OUT)


if __name__ == "__main__":
    main()
