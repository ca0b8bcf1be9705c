"""Soft real time: the deadline loop and clocks, RT set-up of a process, latency statistics."""
