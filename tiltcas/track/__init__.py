"""Dynamic gaits: schedules alpha(t), the FL with alpha' known, and position tracking.

* :mod:`tiltcas.track.schedule`: gait schedules (a fixed gait is the constant schedule);
* :mod:`tiltcas.track.schedule_check`: Condition (17) certified along a schedule;
* :mod:`tiltcas.track.dynamic_feedback`: the FL law with a moving gait;
* :mod:`tiltcas.track.position_loop`: the outer loop that moves the tilts to track X-Y;
* :mod:`tiltcas.track.reference`: position references p_r(t);
* :mod:`tiltcas.track.plant`: the plant options for a gait that moves;
* :mod:`tiltcas.track.tracker`: :class:`~tiltcas.track.tracker.Tracker`, the tracking flight;
* :mod:`tiltcas.track.plots`: figures of tracking flights.
"""
