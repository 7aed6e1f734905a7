"""System identification: the vehicle's parameters from its own flight log.

* :mod:`tiltcas.identify.logs`: the CSV schema, PX4 ULog through ``pyulog``, the checks;
* :mod:`tiltcas.identify.model`: the plant of :mod:`tiltcas.flight.plant` with symbolic parameters;
* :mod:`tiltcas.identify.estimate`: equation error, output error, intervals, identifiability;
* :mod:`tiltcas.identify.excite`: multisine plans and synthetic logs flown on the simulator;
* :mod:`tiltcas.identify.vehicle_file`: the vehicle file with its ``uncertainty``, the robust spread;
* :mod:`tiltcas.identify.plots`: the validation figure.
"""
