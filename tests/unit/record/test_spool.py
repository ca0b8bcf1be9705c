"""hil.record.spool.RowSpool: a spooled record equals the in-memory one (rows, skipped rows, chunk boundaries,
reads of the latest and of earlier rows), keeps one chunk in memory, loses only the chunk a full disk refused;
both nodes record the same with it as without."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from hil.config import gain_set, load_plant_config, load_scenario
from hil.control import make_controller, nominal_model
from hil.node.plant_model import PlantModel
from hil.node.speed_loop import SpeedLoop
from hil.record.spool import RowSpool


def test_a_spooled_record_equals_the_in_memory_one_and_keeps_one_chunk_in_memory(monkeypatch):
    fields = ("a", "b", "c")
    spool = RowSpool(fields, chunk=8)
    ref = np.zeros((100, 3))
    rng = np.random.default_rng(1)
    for i in range(100):
        if i % 13 == 5:  # a skipped row reads as 0, as in a preallocated record
            continue
        row = tuple(rng.normal(size=3))
        spool.put(i, row)
        ref[i] = row
        assert spool.record["b"][i] == ref[i, 1]  # the latest row, read back through the column view
        assert spool.block.shape == (8, 3)
    assert spool.record["c"][3] == ref[3, 2]  # an earlier chunk, from the file
    got = spool.trimmed(97)
    for j, name in enumerate(fields):
        np.testing.assert_array_equal(got[name], ref[:97, j])
    spool_big = RowSpool(fields, chunk=8)  # a column read back in several slices of the file
    for i in range(300):
        spool_big.put(i, tuple(ref[i % 100]))
    monkeypatch.setattr("hil.record.spool.READ_ROWS", 7)
    np.testing.assert_array_equal(np.asarray(spool_big.trimmed(300)["c"]), np.tile(ref[:, 2], 3))
    spool.close()


class FullDisk:
    """A spool file whose writes fail with ENOSPC for the chunks listed (the rest go to a real file)."""

    def __init__(self, inner, refuse):
        self.inner, self.refuse, self.n = inner, set(refuse), 0

    def write(self, data):
        self.n += 1
        if self.n in self.refuse:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.inner.write(data)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_a_chunk_the_disk_refuses_is_lost_alone_and_counted():
    spool = RowSpool(("a",), chunk=4)
    spool._file = FullDisk(spool._file, refuse={2})  # the second chunk (rows 4..7)
    for i in range(20):
        spool.put(i, (float(i + 1),))
    got = np.asarray(spool.trimmed(20)["a"])
    want = np.arange(1.0, 21.0)
    want[4:8] = 0.0
    np.testing.assert_array_equal(got, want)
    assert spool.lost_rows == 4


@pytest.fixture(scope="module")
def plant_inputs():
    return load_plant_config(), load_scenario("paper-load-step")


def test_the_plant_model_records_the_same_with_a_spool(plant_inputs):
    cfg, scen = plant_inputs
    plain, spooled = PlantModel(cfg, scen), PlantModel(cfg, scen, lambda f: RowSpool(f, chunk=64))
    for model in (plain, spooled):
        for k in range(1500):
            model.latch(20.0 if k > 100 else 0.0, 0.0)
            model.advance(k)
            if k % 500 == 0:  # the column view reads the row just recorded
                assert model.record["speed"][k] == np.asarray(model.trimmed_record()["speed"])[k]
    a, b = plain.trimmed_record(), spooled.trimmed_record()
    assert a.keys() == b.keys() and len(a["t"]) == 1500
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert spooled._rows.size == 0  # no per-cycle array of the whole run


def test_the_speed_loop_records_the_same_with_a_spool(plant_inputs):
    cfg, _ = plant_inputs
    _, gains = gain_set(None)
    loops = [SpeedLoop(make_controller("smc-smdo", gains, nominal_model(cfg))),
             SpeedLoop(make_controller("smc-smdo", gains, nominal_model(cfg)),
                       record_store=lambda f: RowSpool(f, chunk=100))]
    for loop in loops:
        loop.on_speed_request({"SpeedReq_Speed": 1500.0, "SpeedReq_Enable": 1})
        for k in range(1234):
            loop.on_feedback({"Fb_Speed": 10.0 * np.sin(k / 50.0) + k, "Fb_Iq": 1.0, "Fb_Id": 0.0}, k)
            if k == 600:
                loop.on_feedback_lost()
    a, b = (loop.trimmed_record() for loop in loops)
    assert a.keys() == b.keys() and len(a["k"]) == 1234
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
