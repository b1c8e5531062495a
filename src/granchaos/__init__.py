"""granchaos: chaotic dynamics of granular flows in a slowly rotating drum.

Discrete-element simulation of the frictional disks of Maghsoodi & Luijten (2016), with the
linearised (tangent-space) dynamics integrated alongside, and the local Lyapunov exponent lambda(t).
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("granchaos")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.2.0+source"

from . import couette, drum  # noqa: E402,F401 (register the geometries: granchaos.geometry)
from . import cell_protocols  # noqa: E402,F401 (register the cell's protocols: granchaos.protocols)
from .config import Config, load_config  # noqa: E402
from .contact_law import ContactParams, contact_force_jvp, contact_forces  # noqa: E402
from .errors import ConfigError, GranchaosError, SimulationError  # noqa: E402
from .reference_data import reference_ensemble  # noqa: E402
from .simulation import Recording, Simulation  # noqa: E402

__all__ = ["Config", "load_config", "ContactParams", "contact_forces", "contact_force_jvp",
           "ConfigError", "GranchaosError", "SimulationError", "Recording", "Simulation",
           "reference_ensemble", "__version__"]
