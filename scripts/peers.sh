#!/usr/bin/env bash
# Install the independent peer programs the tests use: Debian's lammps (binary lmp) and,
# as root, a one-node Slurm (slurm-wlm, munge).
# Needs root (or sudo) and the Debian package registry; skips what is already installed.
_apt_install() {
    local sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    if [ -z "${_GRANCHAOS_APT_UPDATED:-}" ]; then
        $sudo apt-get update -qq >/dev/null
        _GRANCHAOS_APT_UPDATED=1
    fi
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "$@" >/dev/null
}
if ! command -v lmp >/dev/null 2>&1; then
    echo "installing Debian's lammps (peer code for the force and trajectory checks)..."
    _apt_install lammps || echo "warning: could not install lammps; LAMMPS comparisons will be skipped" >&2
fi
# A one-node Slurm for the --slurm tests (the test fixture starts and stops its daemons).
if [ "$(id -u)" -eq 0 ] && ! command -v slurmctld >/dev/null 2>&1; then
    echo "installing Debian's slurm-wlm and munge (one-node Slurm for the --slurm tests)..."
    bash "$(dirname "${BASH_SOURCE[0]}")/slurm.sh" install || echo "warning: could not install Slurm" >&2
fi
