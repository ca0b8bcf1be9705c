"""The applications: sim, run, run-all, drills, replay, report; each drives the nodes."""
