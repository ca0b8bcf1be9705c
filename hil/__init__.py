"""hil-ev: a software hardware-in-the-loop rig for an EV PMSM traction drive."""

__version__ = "0.1.0"
