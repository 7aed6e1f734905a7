"""One closed-loop flight of a fixed gait, on the paper's plant or a real vehicle.

* :mod:`tiltcas.flight.simulator`: :class:`~tiltcas.flight.simulator.Simulator`, RK4 or CVODES;
* :mod:`tiltcas.flight.stability`: the one stability criterion;
* :mod:`tiltcas.flight.starts`: the initial conditions (Section 5.3, or the hover trim);
* :mod:`tiltcas.flight.results`, :mod:`tiltcas.flight.samples`: the typed results;
* :mod:`tiltcas.flight.vehicles`: the vehicle spec, plant options, motor limits, timing;
* :mod:`tiltcas.flight.plant`, :mod:`tiltcas.flight.actuators`,
  :mod:`tiltcas.flight.closed_loop`, :mod:`tiltcas.flight.timing`: a real vehicle's loop;
* :mod:`tiltcas.flight.plots`: figures of flights (no simulation inside).
"""
