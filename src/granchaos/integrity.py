"""Checksums of every dataset: HDF5's Fletcher-32 filter, checked on every read.

Every dataset granchaos writes into an ensemble, run or trajectory (H5MD) file is created with
:func:`checked_options` (``fletcher32=True``, so chunked): HDF5 stores a Fletcher-32 checksum
of each chunk and verifies it whenever the chunk is read, so a damaged byte in a dataset's data
makes the read fail instead of returning a wrong number.  Attributes carry no checksum (HDF5
has none for them); damage to them is found by the readers' checks of names, types and ranges.

* :func:`read_dataset`: read a dataset, turning a checksum failure into one-line GranchaosError
  naming file and dataset;
* :func:`check_file`: read every chunk of every dataset of a file (``granchaos ensemble verify
  --integrity``), without recomputing anything;
* :func:`rewrite_with_checksums`: copy a file, every dataset re-created with the checksum,
  attributes and values bitwise the same (compared after writing).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from .errors import GranchaosError


def checked_options(shape=None, maxshape=None, **options) -> dict:
    """The create_dataset options of a checksummed dataset: ``fletcher32=True`` wherever HDF5
    allows a chunked layout (not for scalars, nor for empty arrays of fixed size), plus
    `options` (chunks, compression, ...)."""
    if shape is not None and (len(shape) == 0 or (0 in shape and maxshape is None)):
        return dict(options, **({} if maxshape is None else {"maxshape": maxshape}))
    out = dict(options, fletcher32=True)
    if maxshape is not None:
        out["maxshape"] = maxshape
    return out


def create_checked(group: h5py.Group, name: str, data=None, shape=None, dtype=None,
                   **options) -> h5py.Dataset:
    """group.create_dataset(name, ...) with a Fletcher-32 checksum where the layout allows."""
    if data is not None:
        if dtype is not None:
            options["dtype"] = dtype
        return group.create_dataset(name, data=data,
                                    **checked_options(np.shape(data), **options))
    return group.create_dataset(name, shape=shape, dtype=dtype, **checked_options(shape, **options))


def damaged(path, where: str, exc: BaseException) -> GranchaosError:
    """The one-line error for a dataset whose data cannot be read back (checksum mismatch)."""
    return GranchaosError(f"{path}: dataset {where} is damaged (its checksum does not match or "
                          f"its data cannot be read: {' '.join(str(exc).split())}); "
                          "check it with granchaos ensemble verify --integrity")


def read_dataset(ds: h5py.Dataset, selection=()) -> np.ndarray:
    """ds[selection], or GranchaosError naming the file and the dataset if HDF5 cannot read it
    (a Fletcher-32 mismatch: a damaged byte in the data)."""
    try:
        return ds[selection]
    except OSError as exc:
        raise damaged(ds.file.filename, ds.name, exc) from None


@dataclass
class IntegrityReport:
    """What :func:`check_file` found: datasets read, of which checksummed, the unchecksummed
    ones (by name) and the damaged ones (name -> HDF5's message)."""

    path: Path
    datasets: int = 0
    checksummed: int = 0
    bytes_read: int = 0
    unchecked: list[str] = field(default_factory=list)
    damaged: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.damaged

    def line(self) -> str:
        if self.damaged:
            name, why = next(iter(self.damaged.items()))
            more = f" (and {len(self.damaged) - 1} more)" if len(self.damaged) > 1 else ""
            return f"{self.path}: dataset {name} is damaged{more}: {why}"
        note = (f"; {len(self.unchecked)} without a checksum (written before checksums; "
                f"e.g. {self.unchecked[0]}): rewrite with `granchaos ensemble checksum`"
                if self.unchecked else "")
        return (f"{self.path}: {self.datasets} datasets read, {self.checksummed} with a "
                f"Fletcher-32 checksum, all intact{note}")


def _datasets(f: h5py.File) -> list[h5py.Dataset]:
    found = []
    f.visititems(lambda name, obj: found.append(obj) if isinstance(obj, h5py.Dataset) else None)
    return found


def open_hdf5(path, mode: str = "r", *, expected: str | None = None,
              error: type[GranchaosError] = GranchaosError) -> h5py.File:
    """h5py.File(path, mode), or a one-line `error` (a GranchaosError subclass) naming the path:
    missing, a directory, not HDF5 (with "(expected `expected`)" when given), or unopenable.
    The opener of the integrity checks and of every ensemble-file reader (which pass
    ``error=EnsembleFileError``)."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: no such file")
    if not path.is_file():
        raise error(f"{path}: not a file")
    if not h5py.is_hdf5(path):
        raise error(f"{path}: not an HDF5 file" + (f" (expected {expected})" if expected else ""))
    try:
        return h5py.File(path, mode)
    except OSError as exc:
        raise error(f"{path}: cannot open as HDF5 ({' '.join(str(exc).split())})") from None


def check_file(path) -> IntegrityReport:
    """Read every chunk of every dataset of HDF5 file `path`, so that HDF5 verifies every
    Fletcher-32 checksum; nothing is recomputed.  A file that cannot be opened (truncated
    superblock, not HDF5) raises GranchaosError."""
    rep = IntegrityReport(Path(path))
    with open_hdf5(path) as f:
        try:
            datasets = _datasets(f)
        except (OSError, RuntimeError, KeyError) as exc:
            raise GranchaosError(f"{path}: its group structure cannot be read "
                                 f"({' '.join(str(exc).split())}); damaged file") from None
        for ds in datasets:
            rep.datasets += 1
            if ds.fletcher32:
                rep.checksummed += 1
            elif ds.size:  # an empty dataset has no data to damage
                rep.unchecked.append(ds.name)
            try:
                _read_all_chunks(ds)
                rep.bytes_read += ds.id.get_storage_size()
            except OSError as exc:
                rep.damaged[ds.name] = " ".join(str(exc).split())
    return rep


def _read_all_chunks(ds: h5py.Dataset) -> None:
    if ds.shape is None or ds.size == 0:
        return
    if ds.chunks is None:
        ds[()]
        return
    for sel in ds.iter_chunks():
        ds[sel]


def rewrite_with_checksums(src, dst) -> dict:
    """Copy HDF5 file `src` into a new file `dst`: the same groups, attributes (copied as they
    are) and datasets, every dataset re-created with a Fletcher-32 checksum (its chunking,
    compression, maxshape and dtype kept).  The copy is written to a temporary sibling, every
    value compared with the source bit for bit (by bytes, so NaNs compare by their bits too),
    then renamed to `dst`.  Returns {"datasets": n, "checksummed": k, "out": dst}."""
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise GranchaosError(f"{dst} exists; choose another --out (the output is never overwritten)")
    if src.resolve() == dst.resolve():
        raise GranchaosError(f"{dst} is also the input")
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    try:
        with open_hdf5(src) as fin:
            libver = fin.libver
            with h5py.File(tmp, "w", libver=libver) as fout:
                _copy_attrs(fin, fout)
                n = _copy_group(fin, fout)
        checked = _compare_files(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {"datasets": n, "checksummed": checked, "out": str(dst)}


def _copy_attrs(a, b) -> None:
    for key in a.attrs:
        b.attrs.create(key, a.attrs[key], dtype=a.attrs.get_id(key).dtype)


def _copy_group(gin: h5py.Group, gout: h5py.Group) -> int:
    n = 0
    for name, obj in gin.items():
        if isinstance(obj, h5py.Group):
            sub = gout.create_group(name)
            _copy_attrs(obj, sub)
            n += _copy_group(obj, sub)
        elif isinstance(obj, h5py.Dataset):
            opts = {"compression": obj.compression, "compression_opts": obj.compression_opts,
                    "shuffle": obj.shuffle}
            if obj.chunks is not None:
                opts["chunks"] = obj.chunks
            opts = {k: v for k, v in opts.items() if v not in (None, False)}
            if obj.shape == () or obj.size == 0:
                opts = {}
            out = gout.create_dataset(name, shape=obj.shape, dtype=obj.dtype,
                                      **checked_options(obj.shape, obj.maxshape
                                                        if obj.maxshape != obj.shape else None,
                                                        **opts))
            if obj.size:
                out[()] = read_dataset(obj)
            _copy_attrs(obj, out)
            n += 1
    return n


def _compare_files(a_path: Path, b_path: Path) -> int:
    """Every dataset and attribute of `a_path` present in `b_path` with the same dtype, shape
    and bytes; GranchaosError naming the first difference.  Returns b's checksummed count."""
    checked = 0
    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        names = []
        a.visititems(lambda name, obj: names.append(name))
        for obj_a, obj_b in [(a, b)] + [(a[n], b[n]) for n in names]:
            for key in obj_a.attrs:
                if not _same_bytes(obj_a.attrs[key], obj_b.attrs[key]):
                    raise GranchaosError(f"{b_path}: attribute {key} of {obj_a.name} differs "
                                         "from the source after the copy")
            if isinstance(obj_a, h5py.Dataset):
                if obj_a.dtype != obj_b.dtype or obj_a.shape != obj_b.shape or not _same_bytes(
                        obj_a[()], obj_b[()]):
                    raise GranchaosError(f"{b_path}: dataset {obj_a.name} differs from the "
                                         "source after the copy")
                checked += bool(obj_b.fletcher32)
    return checked


def _same_bytes(x, y) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.dtype.kind == "O":
        return all(a == b for a, b in zip(x.ravel(), y.ravel()))
    return x.tobytes() == y.tobytes()


# -- files without checksums of their own (GSD): a sha256 digest beside the file ----------------

def digest_path(path) -> Path:
    """PATH.sha256: the digest of a file whose format has no checksums (GSD), in the format of
    ``sha256sum`` (so ``sha256sum -c PATH.sha256`` checks it too)."""
    path = Path(path)
    return path.with_name(path.name + ".sha256")


def _sha256(path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_digest(path) -> None:
    """Write PATH.sha256 for a finished file (called when its writer closes it)."""
    path = Path(path)
    digest_path(path).write_text(f"{_sha256(path)}  {path.name}\n")


def check_digest(path) -> bool | None:
    """True if PATH.sha256 exists and matches the file, None if there is none (a file still
    being written, or written by another program: read unchecked); a mismatch raises
    GranchaosError naming the file."""
    side = digest_path(path)
    if not side.is_file():
        return None
    stored = side.read_text().split()[0] if side.read_text().split() else ""
    if stored != _sha256(path):
        raise GranchaosError(f"{path} is damaged: its sha256 does not match {side.name} (a "
                             "changed byte since its writer closed it)")
    return True
