"""A run's run.rrd read back through Rerun's own dataframe API (datafusion, the `rerun-sdk[catalog]` extra), in
the project's venv: the recorded rows equal the run's signals.npz exactly (issue 10, item 5)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

pytestmark = [pytest.mark.bus, pytest.mark.timeout(150)]


def test_run_rrd_reads_back_through_the_dataframe_api(bus_spec, tmp_path, scenario):
    from rerun.chunk import RrdReader

    from hil.app.runner import RunOptions, run
    from hil.record.signals import load

    result = run(RunOptions(scenario=scenario, controller="smc-smdo", bus=bus_spec, rt=False, out=tmp_path))
    sig = load(tmp_path / "signals.npz")
    store = RrdReader(result["outputs"]["rrd"]).stream().collect()
    df = store.reader(index="sim_time", contents="/current")  # a datafusion DataFrame
    table = df.to_arrow_table().sort_by("sim_time")
    names = store.reader(index=None, contents="/current").to_arrow_table()
    series = names.column("/current:SeriesLines:names").to_pylist()[0]
    values = np.array(table.column("/current:Scalars:scalars").to_pylist(), dtype=np.float64)
    t_ns = table.column("sim_time").cast(pa.int64()).to_numpy()

    n = len(sig["t"])
    assert n == round(scenario.duration_s * 1000) and table.num_rows == n
    assert np.array_equal(t_ns, np.array([round(float(t) * 1e9) for t in sig["t"]], dtype=np.int64))
    for name, key in (("iq_a", "iq"), ("iq_ref_a", "iq_ref"), ("id_a", "id")):
        assert np.array_equal(values[:, series.index(name)], sig[key]), name
    assert np.ptp(values[:, series.index("iq_ref_a")]) > 50.0  # a real load step, not an empty recording
