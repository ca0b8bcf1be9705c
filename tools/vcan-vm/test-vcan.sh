#!/bin/bash
# `make test-vcan`: the bus tests on a real SocketCAN vcan0, in a QEMU guest booting Debian's kernel (this
# machine's kernel has no CAN). One boot, one pytest session in the guest against socketcan:vcan0 with the
# project's .venv; JUnit XML and logs in $LAB (default out/vcan/); exit status = the tests'. Prints how many
# tests ran on socketcan:vcan0 (passed or failed, not skipped), read back from the JUnit XML.
#   env: LAB, VM_TIMEOUT (s, default 720: the guest's budget), TESTS (pytest arguments; default below)
set -uo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
cd "$REPO"
export LAB=${LAB:-$REPO/out/vcan}
PY=$REPO/.venv/bin/python
[ -x "$PY" ] || { echo "error: no .venv here: run 'make setup' first" >&2; exit 2; }
# What runs in the guest: the SocketCAN tests, then the lock-step and functional bus tests (real-time timing
# means nothing under emulated timers; see README "Real SocketCAN in a guest"). Order: tests/vcan first.
# Not here: test_replay_bus.py (hil replay paces frames on the wall clock, which emulated timers cannot keep:
# 150 of 500 commands arrived in the guest); it runs on the host's bus.
TESTS=${TESTS:-tests/vcan
tests/integration/test_bus_lockstep.py
tests/integration/test_bus_candump.py
tests/integration/test_bus_frames.py::test_own_crc_matches_the_standard_check_values
tests/integration/test_bus_frames.py::test_lockstep_frames_decode_with_valid_counters_and_crcs}
"$HERE/setup.sh" || exit 2
mkdir -p "$LAB"
rm -rf "$LAB/junit.xml" "$LAB/pytest.log" "$LAB/pytest-tmp"

# Warm the caches the guest reads from the host's (read-only) tree, so nothing is compiled under
# emulation: Python bytecode, pytest's rewritten test modules, and numba's kernels. numba keys its cache on
# the CPU; NUMBA_CPU_NAME=generic makes the host's entries the guest's too (QEMU's CPU is not the host's).
export NUMBA_CPU_NAME=generic
t0=$(date +%s)
"$PY" -m compileall -q hil tests >/dev/null || exit 2
"$PY" -m hil.cli.main sim paper-load-step --controller pi --json >/dev/null || exit 2
# hil sim runs the compiled path, which inlines the plant kernel; the daemons call it through the Python
# nodes (hil.plant.system.Plant), a signature of its own: a bus-fault scenario takes that path
"$PY" -m hil.cli.main sim drill-command-faults --controller pi --json >/dev/null || exit 2
# shellcheck disable=SC2086
HIL_TEST_BUS=socketcan:vcan0 "$PY" -m pytest -q -p no:cacheprovider --collect-only $TESTS >/dev/null || exit 2
echo "vcan-vm: host caches warm ($(( $(date +%s) - t0 )) s)"

# shellcheck disable=SC2086
"$HERE/run-in-vm.sh" "export HIL_TEST_BUS=socketcan:vcan0 HIL_VCAN_GUEST=1 HIL_TEST_NO_TWIN=1 NUMBA_CPU_NAME=generic HIL_TEST_TIMEOUT_SCALE=\${HIL_TEST_TIMEOUT_SCALE:-12}
$PY -m pytest -p no:cacheprovider -ra --junitxml=$LAB/junit.xml -o junit_family=xunit2 \
  --basetemp=$LAB/pytest-tmp $(echo $TESTS) > $LAB/pytest.log 2>&1"
rc=$?
tail -n 30 "$LAB/pytest.log" 2>/dev/null
"$PY" - "$LAB/junit.xml" "$rc" <<'PYEOF'
import sys
import xml.etree.ElementTree as ET

path, rc = sys.argv[1], int(sys.argv[2])
try:
    root = ET.parse(path).getroot()
except (OSError, ET.ParseError) as exc:
    print(f"test-vcan: no JUnit XML from the guest ({exc}); guest exit status {rc}")
    sys.exit(0)
bus = {p.get("name"): p.get("value") for p in root.iter("property")}.get("hil_test_bus")
cases = list(root.iter("testcase"))
outcome = {"failed": 0, "error": 0, "skipped": 0}
for c in cases:
    for kind in ("failure", "error", "skipped"):
        if c.find(kind) is not None:
            outcome[{"failure": "failed"}.get(kind, kind)] += 1
            break
ran = len(cases) - outcome["skipped"]
print(f"test-vcan: {ran} tests ran on {bus} in the guest ({ran - outcome['failed'] - outcome['error']} "
      f"passed, {outcome['failed']} failed, {outcome['error']} errors), {outcome['skipped']} skipped; "
      f"JUnit XML {path}")
PYEOF
[ "$rc" -eq 0 ] || echo "test-vcan: FAILED (exit $rc); guest logs: $LAB/pytest.log, $LAB/job/"
exit "$rc"
