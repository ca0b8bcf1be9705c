"""CAN layer: DBC codec with E2E protection (``codec``, ``e2e``), bus opening (``bus``), private netns (``netns``).

Import the submodules directly (``from hil.canbus.codec import Codec``); this package imports nothing
at load time so that ``import hil.canbus`` stays free of side effects and cheap.
"""
