"""The paper's vehicle and law: parameters, dynamics, feedback linearization, gains.

* :mod:`tiltcas.model.params`: the vehicle, gains, simulation and stability parameters;
* :mod:`tiltcas.model.dynamics`: the plant of Eqs. (1)-(7) and the design model of Eq. (8);
* :mod:`tiltcas.model.feedback`: the FL law of Eqs. (9)-(15), derived by CasADi;
* :mod:`tiltcas.model.gains`: the error dynamics of the third-order PD loops;
* :mod:`tiltcas.model.reference`: the references y_r(t) and their derivatives;
* :mod:`tiltcas.model.rk4`: n RK4 steps of a closed loop as one CasADi Function;
* :mod:`tiltcas.model.numpy_oracle`: the plant and the law written by hand in NumPy, an
  independent oracle for the tests and the benchmarks' baseline.
"""
