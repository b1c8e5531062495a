#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs granchaos (in .venv) and the peer programs
# the tests compare against (Debian's lammps), then runs pytest.  Extra arguments go to pytest,
# e.g. `scripts/test.sh -m slow` for the long physics runs.
#
# Without arguments it then reruns the kernel, SIMD and reproducibility tests with Numba compiling
# for other x86-64 targets than the host (docs/reproducibility.md): GRANCHAOS_CPU_TARGETS, default
# "generic" (SSE2 only); e.g. GRANCHAOS_CPU_TARGETS="generic haswell" adds AVX2 without AVX-512,
# GRANCHAOS_CPU_TARGETS="" skips the reruns; then it builds the docs site (-W) and checks the
# wheel and the sdist in fresh environments (GRANCHAOS_DOCS=0, GRANCHAOS_WHEEL_CHECK=0 skip them).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
source scripts/peers.sh
python -m pytest -q -p no:cacheprovider "$@"
[ "$#" -eq 0 ] || exit 0

KERNEL_TESTS=(tests/test_simd.py tests/test_integrate_lanes.py tests/test_engine.py
              tests/test_spectrum.py tests/test_contact.py tests/test_tangent.py
              tests/test_friction.py tests/test_frictional_lanes.py tests/test_skeleton.py
              tests/test_reproducibility.py tests/test_drum_frame_speed.py tests/test_couette_walls.py
              tests/test_coulomb_cap.py tests/test_cell_sim.py tests/test_cell_friction.py
              tests/test_finite_lyapunov.py)
for target in ${GRANCHAOS_CPU_TARGETS-generic}; do
    echo "== kernel tests with NUMBA_CPU_NAME=$target (no host CPU features) =="
    cache=$(mktemp -d)
    # An empty feature list: LLVM's defaults for that CPU, nothing added from the host.
    NUMBA_CPU_NAME="$target" NUMBA_CPU_FEATURES="" NUMBA_CACHE_DIR="$cache" \
        python -m pytest -q -p no:cacheprovider "${KERNEL_TESTS[@]}"
    rm -rf "$cache"
done

# The docs site, built with warnings as errors (every public name documented; the tutorial and the
# example gallery run): GRANCHAOS_DOCS=0 skips it.
if [ "${GRANCHAOS_DOCS:-1}" != 0 ]; then
    echo "== docs site (bash scripts/docs.sh, -W) =="
    bash scripts/docs.sh
fi
# The wheel and the sdist, installed into fresh environments, pass fast tests and run
# `granchaos reproduce --runs 2`: GRANCHAOS_WHEEL_CHECK=0 skips it.
if [ "${GRANCHAOS_WHEEL_CHECK:-1}" != 0 ]; then
    echo "== wheel and sdist (bash scripts/wheel_check.sh) =="
    bash scripts/wheel_check.sh
fi
