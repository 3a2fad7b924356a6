"""Old import path of the twin NI-DAQmx gRPC server, now :mod:`acq.devices.twins.daq_server`
(kept for ``bench/daq_grpc.py``)."""

from .twins.daq_server import TwinDaqServer

__all__ = ["TwinDaqServer"]
