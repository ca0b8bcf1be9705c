"""What a run records: the signal groups and names, and which groups are recorded at the 10 ms rate.

Kept apart from :mod:`hil.record.telemetry` (the only Rerun importer) so that the daemons can name and check
their signals without importing the Rerun SDK into a real-time process.
"""

from __future__ import annotations

#: Signal groups → signals, in the order used for multi-series entities. The blueprint is built from this table.
GROUPS: dict[str, tuple[str, ...]] = {
    "speed": ("actual_rpm", "reference_rpm"),
    "current": ("iq_a", "id_a", "iq_ref_a", "id_ref_a"),
    "torque": ("electromagnetic_nm", "load_nm"),
    "observer": ("d_hat_nm", "d_true_nm", "sliding"),
    "vehicle": ("speed_kmh", "grade_pct"),
    "inverter": ("vdc_v", "state"),
    "timing/plant": ("lateness_us", "compute_us", "round_trip_us", "frame_age_us", "misses"),
    "timing/ctrl": ("lateness_us", "compute_us", "round_trip_us", "frame_age_us", "misses"),
    "e2e/plant": ("state", "errors"),
    "e2e/ctrl": ("state", "errors"),
}

#: The daemons' ``decimation``: groups recorded at a tenth of the loop rate (every 10th row, the 10 ms rate
#: of their CAN frames). Each entity costs ~0.9 MB/min of time column at 1 kHz; decimating these keeps a run
#: near 10 MB/min. Producers that care about peaks (timing) log the maximum of the last 10 rows in the kept row.
SLOW_GROUPS: dict[str, int] = {"vehicle": 10, "inverter": 10, "timing/plant": 10, "timing/ctrl": 10,
                              "e2e/plant": 10, "e2e/ctrl": 10}

#: Every valid flat signal name, ``"group/signal"``.
SIGNALS: tuple[str, ...] = tuple(f"{g}/{s}" for g, sigs in GROUPS.items() for s in sigs)
