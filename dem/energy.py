"""Energy accounting of a DEM run: balance, warning, time-series recorder.

Terms (all J per metre of rod):

* kinetic: discs (translation + rotation) and free bodies;
* strain: normal springs ``kn (delta - delta0)^2 / 2`` and tangential springs ``ks s^2 / 2``;
* potential: gravity, ``-m g . x`` of discs and free bodies;
* viscous: energy dissipated by the normal and tangential dashpots;
* friction: energy dissipated by Coulomb slip: what the discs and bodies delivered to the
  tangential spring + slider elements (with step-mean velocities) minus what the springs
  store now, which includes the spring energy lost when a contact opens; a per-contact
  estimate (slider force times slip) is reported beside it as ``friction_slip_estimate``;
* external work: done by prescribed-motion bodies through their contact forces and by
  the applied forces and torques of free bodies.

Balance: ``residual = kinetic + strain + potential + viscous + friction - external -
E_mech(0)``. The dashpot and tangential-spring powers are taken with the step-mean
relative velocity of each contact, which is how symplectic Euler changes kinetic energy
(the second half of each step's term is booked at the next step, with that step's
contact normal: see ``dem._kernels``, "PENDING"); the residual is then the integrator's
own error on the normal springs (its shadow-energy oscillation, and an O(dt) loss or gain
at each impact).
"""

from __future__ import annotations

import logging

import numpy as np

from dem import config
from dem.model import EnergyLedger

log = logging.getLogger(__name__)

SERIES_KEYS = ("time", "kinetic", "strain", "potential", "viscous", "friction", "external_work", "residual",
               "error_rel")


def balance(terms: dict, ledger: EnergyLedger) -> dict:
    """Combine current energy terms with the cumulative flows of a ledger.

    Parameters
    ----------
    terms : dict
        From :meth:`dem.engine.Simulation.energy_terms` (J/m).
    ledger : EnergyLedger
        Cumulative flows and the starting values.

    Returns
    -------
    dict
        ``terms`` plus ``viscous``, ``friction``, ``external_work``, ``gravity_work``,
        ``mechanical``, ``residual``, ``scale`` and ``error_rel`` (see module docstring;
        ``scale`` = |external work| + |gravity work| + kinetic and spring energy at the
        start: the energy that entered the system).
    """
    out = dict(terms)
    mech = terms["kinetic"] + terms["strain"] + terms["potential"]
    e0 = ledger.initial_mechanical if ledger.initial_mechanical is not None else mech
    pe0 = ledger.initial_potential if ledger.initial_potential is not None else terms["potential"]
    stored0 = ledger.initial_stored if ledger.initial_stored is not None else 0.0
    grav = pe0 - terms["potential"]
    ut0 = ledger.initial_tangential if ledger.initial_tangential is not None else 0.0
    ledger.dissipated_friction = ledger.tangential_input - (terms["strain_tangential"] - ut0)
    ledger.gravity_work = grav
    resid = mech + ledger.dissipated_viscous + ledger.dissipated_friction - ledger.work_external - e0
    scale = abs(ledger.work_external) + abs(grav) + abs(stored0)
    out.update(
        viscous=ledger.dissipated_viscous,
        friction=ledger.dissipated_friction,
        friction_slip_estimate=ledger.slip_estimate,
        external_work=ledger.work_external,
        gravity_work=grav,
        mechanical=mech,
        residual=resid,
        scale=scale,
        error_rel=abs(resid) / scale if scale > config.ENERGY_MIN_SCALE else 0.0,
    )
    return out


def warn_if_unbalanced(e: dict, threshold: float = config.ENERGY_WARN_REL) -> bool:
    """Log a warning when the relative balance error exceeds ``threshold``; returns True if it does."""
    if e["error_rel"] > threshold:
        log.warning(
            "ENERGY BALANCE ERROR %.3g%% exceeds %.3g%% (residual %.4g J/m of %.4g J/m throughput): "
            "the time step is probably too large", 100 * e["error_rel"], 100 * threshold, e["residual"], e["scale"])
        return True
    return False


class EnergyRecorder:
    """Callback that records the energy balance as a time series.

    Use as ``sim.run(n, callbacks=[(every, recorder)])``; ``recorder.series()`` returns
    a dict of arrays keyed by :data:`SERIES_KEYS`. Each record checks the balance and
    warns (once per run) when its relative error exceeds ``threshold``.
    """

    def __init__(self, threshold: float = config.ENERGY_WARN_REL):
        self.threshold = float(threshold)
        self.rows: list[tuple] = []
        self.warned = False

    def __call__(self, sim) -> None:
        e = sim.energy()
        self.rows.append((sim.time,) + tuple(e[k] for k in SERIES_KEYS[1:]))
        if not self.warned and e["error_rel"] > self.threshold:
            self.warned = warn_if_unbalanced(e, self.threshold)

    def series(self) -> dict:
        """The recorded time series, dict of ndarray of shape (R,) (J/m, time in s)."""
        a = np.array(self.rows, dtype=np.float64).reshape(-1, len(SERIES_KEYS))
        return {k: a[:, c] for c, k in enumerate(SERIES_KEYS)}

    def max_error(self) -> float:
        """Largest relative balance error recorded."""
        return max((r[-1] for r in self.rows), default=0.0)


__all__ = ["balance", "warn_if_unbalanced", "EnergyRecorder", "SERIES_KEYS"]
