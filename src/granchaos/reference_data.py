"""Shipped reference ensembles: binned ensemble files installed with granchaos as package data.

The files live in ``granchaos/data/reference/`` (``src/granchaos/data/reference/`` in the source
tree; its README says exactly which commands made each file).  :func:`reference_ensemble` finds
one in an installed or an editable granchaos; the environment variable ``GRANCHAOS_REFERENCE_DIR``
points it at another directory instead (tests, or a bigger ensemble of one's own).

    from granchaos import reference_ensemble
    path = reference_ensemble()          # Path of pair-seed0.h5, or None if it is not shipped
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

REFERENCE_ENV = "GRANCHAOS_REFERENCE_DIR"
"""Environment variable: a directory to look for reference ensembles in instead of the package's."""

DEFAULT_REFERENCE = "pair-seed0.h5"
"""The shipped binned pair ensemble of ensemble seed 0 (runs 0 .. N-1, Table 1 config)."""


def reference_dir() -> Path:
    """The directory of the reference ensembles: $GRANCHAOS_REFERENCE_DIR, else the package's
    ``data/reference`` folder."""
    override = os.environ.get(REFERENCE_ENV)
    if override:
        return Path(override)
    return Path(str(resources.files("granchaos").joinpath("data", "reference")))


def reference_ensemble(name: str = DEFAULT_REFERENCE) -> Path | None:
    """Path of the shipped reference ensemble `name` (an HDF5 file in :func:`reference_dir`), or
    None if it is not there.  A Git LFS pointer or other non-HDF5 placeholder counts as absent."""
    path = reference_dir() / name
    if not path.is_file():
        return None
    import h5py

    return path if h5py.is_hdf5(path) else None


def reference_ensembles() -> list[Path]:
    """Every HDF5 file in :func:`reference_dir`, sorted by name."""
    d = reference_dir()
    if not d.is_dir():
        return []
    import h5py

    return sorted(p for p in d.glob("*.h5") if p.is_file() and h5py.is_hdf5(p))
