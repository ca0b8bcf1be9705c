"""The firmware's current references skip the envelope's edge search where its result is not used: the same
numbers as the full search (current_refs_searched), bit for bit, over motoring and braking, MTPA and
field weakening, surface (Ld = Lq) and interior (Ld < Lq) machines, several DC-link voltages; the speed
controllers' envelope limits likewise skip the edge search below base speed, with the search's numbers."""

from __future__ import annotations

import numpy as np
import pytest

from hil.plant.envelope import (CURRENT_LIMITED_HEADROOM_A, _edge_torque, current_refs, current_refs_searched,
                                iq_limits, iq_limits_searched, iq_voltage_bounds)

MACHINES = {"spm": (0.48, 0.0035, 0.0035, 0.145, 4.0), "ipm": (0.48, 0.0025, 0.0045, 0.12, 4.0)}


@pytest.mark.parametrize("machine", MACHINES)
def test_shortcut_gives_the_searched_references(machine):
    rs, ld, lq, flux, pp = MACHINES[machine]
    imax = 250.0
    taken = searched = 0
    for v in (433.0 * 0.99, 300.0, 200.0):
        for rpm in np.linspace(-9000.0, 9000.0, 61):
            we = pp * rpm * np.pi / 30.0
            for t_ref in np.linspace(-260.0, 260.0, 53):
                got = current_refs(t_ref, we, v, imax, rs, ld, lq, flux, pp)
                assert got == current_refs_searched(t_ref, we, v, imax, rs, ld, lq, flux, pp), (v, rpm, t_ref)
                sign = 1.0 if t_ref >= 0.0 else -1.0
                if abs(t_ref) < _edge_torque(0.0, sign, we, v, imax, rs, ld, lq, flux, pp):
                    taken += 1
                else:
                    searched += 1
    assert taken > 1000 and searched > 1000  # both branches were exercised


@pytest.mark.parametrize("machine", MACHINES)
def test_the_controllers_limits_skip_the_search_and_give_its_numbers(machine):
    """iq_limits (the speed controllers' clamp) against the full search, bit for bit, from standstill (both
    zeros) through base speed (where the shortcut stops applying) to field weakening, at several voltages;
    the shortcut must be taken below base speed on the surface machine and never on the interior one."""
    rs, ld, lq, flux, pp = MACHINES[machine]
    imax = 250.0
    taken = 0
    speeds = np.concatenate([[0.0, -0.0], np.linspace(-9000.0, 9000.0, 1801), np.linspace(900.0, 1300.0, 4001)])
    for v in (433.0 * 0.99, 445.0, 300.0, 200.0):
        for rpm in speeds:
            w = rpm * np.pi / 30.0
            got = iq_limits(w, v, imax, rs, ld, lq, flux, pp)
            assert got == iq_limits_searched(w, v, imax, rs, ld, lq, flux, pp), (v, rpm)
            lo, hi, ok = iq_voltage_bounds(0.0, pp * w, v, rs, ld, lq, flux)
            taken += ok and hi > imax + CURRENT_LIMITED_HEADROOM_A and ld == lq
    assert (taken > 2000) if machine == "spm" else (taken == 0)
