"""FASTSim (NREL, PyPI fastsim) against `hil sim` on the same car and cycle: wheel (tractive) energy within
2 %, and both ledgers close so the battery difference is the sum of the component differences.

The node path runs ~10x real time on a quiet machine, so the test drives the first 130 s of UDDS (to its
first stop: the car is at rest at both ends, no kinetic energy in either side's tractive figure) and the
first 90 s of HWFET (its speed at the end is the trace's within the band on both sides); the full cycles are
compared by `hil report` (README "Energy")."""

from __future__ import annotations

import pytest

pytest.importorskip("fastsim")

from hil.app.energy import fastsim_comparison  # noqa: E402
from hil.app.report.energy import energy_markdown  # noqa: E402
from hil.config import load_plant_config  # noqa: E402

CFG = load_plant_config()


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("cycle,seconds", [("udds", 130.0), ("hwfet", 90.0)])
def test_wheel_energy_agrees_with_fastsim_within_2_percent(cycle: str, seconds: float) -> None:
    r = fastsim_comparison(CFG, cycle, "smc-smdo", seconds)
    ours, theirs = r["energy"], r["fastsim"]
    assert theirs["wheel"] > 50.0  # a real stretch of driving, not an idle window
    assert ours["wheel_wh"] == pytest.approx(theirs["wheel"], rel=0.02)
    assert ours["road_wh"]["aero"] + ours["road_wh"]["rolling"] == pytest.approx(
        theirs["aero"] + theirs["rolling"], rel=0.02)
    # FASTSim's own ledger closes (battery = motor/inverter + transmission + wheels + brakes) ...
    assert theirs["battery"] == pytest.approx(theirs["motor_inverter"] + theirs["transmission"] + theirs["wheel"]
                                              + theirs["brakes"], abs=0.01)
    # ... and ours, so the battery's difference is the sum of the components' (rounded to 0.01 Wh each)
    rows = {row["component"]: row for row in r["rows"]}
    parts = [row["difference_wh"] for name, row in rows.items()
             if not name.startswith("  ") and not name.startswith(("battery", "regenerated"))]
    assert rows["battery (net, terminals)"]["difference_wh"] == pytest.approx(sum(parts), abs=0.1)
    # hil report's table shows them side by side, the battery row last but one
    md = "\n".join(energy_markdown({cycle: r}))
    assert f"| battery (net, terminals) | {ours['battery_wh']:.1f} | {theirs['battery']:.1f} |" in md
    assert f"| wheels (net tractive) | {ours['wheel_wh']:.1f} | {theirs['wheel']:.1f} |" in md
