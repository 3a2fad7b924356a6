"""Test twins behind the real device protocols: simulators for tests, ``acq twin-serve`` and
``acq twin-daq-server``.

- ``daq_server``: the twin NI-9220 behind the NI-DAQmx gRPC service (``TwinDaqServer``);
- ``spindle_plc``: the spindle PLC for ``pyads.testserver.AdsTestServer`` (``TwinSpindlePlc``);
- ``robot_node``: the robot as a second DDS participant (``TwinRobotNode``);
- ``served``: one closed-loop twin plant behind all four protocols (``ServedTwin``).

The real backends (``spindle_ads``, ``robot_dds``, ``daq_nidaqmx``, ``thermal_opencv``) never import
this package; it imports them (the wire types) and nothing here is imported on ``import acq.devices.twins``.
"""
