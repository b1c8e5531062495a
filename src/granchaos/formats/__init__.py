"""File formats other than the ensemble file (:mod:`granchaos.ensemble_file`): one module each.

* :mod:`granchaos.formats.run_file` -- HDF5 run files and saved states (``granchaos-run/1``),
  and the provenance every granchaos file records;
* :mod:`granchaos.formats.run_stream` -- a run's record streamed to its run file in chunks;
* :mod:`granchaos.formats.h5md` -- H5MD 1.1 trajectories (writer and reader);
* :mod:`granchaos.formats.gsd` -- GSD trajectories (HOOMD-blue's schema, writer and reader);
* :mod:`granchaos.formats.lammps` -- LAMMPS data and dump files, extended XYZ.

Every HDF5 dataset is written and read through :mod:`granchaos.integrity` (a checksum on each).
"""
