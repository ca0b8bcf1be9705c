"""Recording: Rerun (the only importer), CAN logs, the signal record of a run."""
