"""rodshear dem package: a 2D discrete element engine for rods (discs) and rigid polygons.

Main entry points::

    from dem import Discs, Body, ContactParams, ContactLaw, Contacts, State, Simulation

* :mod:`dem.model` -- the data model (SI, per metre of rod).
* :mod:`dem.engine` -- :class:`Simulation`, the step loop and read-outs.
* :mod:`dem.energy` -- energy balance and recorder.
* :mod:`dem._kernels` -- every compiled kernel.
* :mod:`dem._sync` -- atomics and the barrier of the threads of a run.
"""

from dem.model import (  # noqa: F401
    DISC_BOX,
    DISC_DISC,
    DISC_PLATE,
    Body,
    ContactLaw,
    ContactParams,
    Contacts,
    Discs,
    EnergyLedger,
    State,
    paper_law,
)


def __getattr__(name):
    # the engine pulls in numba kernels; import it only when asked for
    if name in ("Simulation", "ContactForces"):
        from dem import engine

        return getattr(engine, name)
    raise AttributeError(f"module 'dem' has no attribute {name!r}")


__all__ = ["Discs", "Body", "ContactParams", "ContactLaw", "Contacts", "EnergyLedger", "State", "Simulation",
           "ContactForces", "paper_law", "DISC_DISC", "DISC_BOX", "DISC_PLATE"]
