"""The memory a drive cycle costs on the protocol nodes (what `hil sim` and both daemons drive): the per-cycle
record and nothing else that grows with the run. README "Vehicle acceptance" states the figures: the plant's
record is 14 float64 per cycle (112 B), the scenario's per-cycle inputs 32 B (hil.scenario.Schedule: t and three
float64 arrays), the controller's record 7 float64 (56 B, grown by doubling): ~0.26 kB per cycle, ~0.46 GB for an
1800 s WLTC, bounded by the longest scenario (3600 s). Nothing else may grow per cycle (frames, events, E2E state)."""

from __future__ import annotations

import gc
import tracemalloc

from hil.app.sim import make_nodes, run_nodes
from hil.config import gain_set, load_plant_config, load_scenario
from hil.cycles import excerpt_scenario
from hil.node.plant_model import RECORD_FIELDS
from hil.node.speed_loop import CTRL_RECORD_FIELDS

CFG = load_plant_config()


def _held_bytes(duration_s: float) -> tuple[int, int]:
    """(bytes the two nodes hold after driving the first duration_s of UDDS, cycles)."""
    sc = excerpt_scenario(load_scenario("cycle-udds"), 0.0, duration_s)
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        plant, ctrl = make_nodes(sc, "smc-smdo", gain_set(None)[1], CFG)
        run_nodes(plant, ctrl)
        gc.collect()
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert plant.model.k == plant.n_cycles
    return held, plant.n_cycles


def test_a_cycle_grows_the_nodes_by_their_records_only() -> None:
    _held_bytes(1.0)  # caches filled once per process (the DBC's codec, numba's dispatch) are not the run's
    short, n_short = _held_bytes(4.0)
    long, n_long = _held_bytes(16.0)
    per_cycle = (long - short) / (n_long - n_short)
    plant_row = 8 * len(RECORD_FIELDS)  # 112 B
    ctrl_row = 8 * len(CTRL_RECORD_FIELDS)  # 56 B; its arrays double, so up to 2x that
    schedule_row = 8 + 3 * 8  # the scenario's inputs: t and 3 float64 arrays (they were Python float lists, 32 B each)
    assert plant_row + schedule_row <= per_cycle <= plant_row + schedule_row + 2 * ctrl_row + 16, per_cycle
