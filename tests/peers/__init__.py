"""Independent peer codes used to cross-check the granchaos engine.

``peers.lammps`` drives the LAMMPS binary ``lmp`` (Debian package, 29Sep2021
update 2 / 20220106) with ``pair_style granular`` set up to reproduce Eq. (1)
of Maghsoodi & Luijten (2016) exactly.
"""
