"""The same sweep on the local engine and on a 2-worker dask LocalCluster (loopback): identical tables."""

from __future__ import annotations

import pytest

from hil.app.sweep import build_job, run_sweep
from hil.app.sweep.outputs import table
from hil.config import gain_set, load_plant_config, load_scenario


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_local_and_dask_give_identical_tables():
    from distributed import LocalCluster

    job = build_job(load_scenario("paper-load-step"), load_plant_config(), ["pi", "smc-smdo"],
                    [gain_set("fair"), gain_set("paper")],
                    ["mechanics.inertia_kgm2=±50%", "motor.rs_ohm=N(±20%)", "load_torque[0].nm=[10,40,60]"],
                    seed=11)
    local = table(run_sweep(job, 40, engine="local", progress=False).rows, job)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert len(cluster.workers) == 2
        remote = run_sweep(job, 40, engine="dask", scheduler=cluster.scheduler_address, progress=False)
    dask_table = table(remote.rows, job)
    assert local.num_rows == 40 * 4
    assert local.equals(dask_table)
    # and a LocalCluster the sweep starts itself
    own = run_sweep(job, 6, engine="dask", workers=2, progress=False)
    assert table(own.rows, job).equals(local.slice(0, 6 * 4))
