"""Readers for recorded pushing logs, with sensor-health checks.

- :func:`read_mitpush`: one MIT pushing dataset file (HDF5 or its JSON twin) as a
  :class:`jaxpush.run.Run` at 100 Hz ticks, with a synthesised tag channel;
- :func:`check_streams`: the faults found in a recording, without raising;
- :func:`data_dir`, :func:`mitpush_dir`: where the datasets are (``$JAXPUSH_DATA``);
- :class:`SensorFault` (also ``jaxpush.SensorFault``): raised for a faulty stream;
- :class:`CameraFrames`: camera frames to write into an MCAP log;
- :mod:`jaxpush.io.mcap`: jaxpush's own MCAP logs (``docs/log-format.md``): ``write``, ``read``,
  ``add_estimates``;
- :mod:`jaxpush.io.topics`: the topic names of logs, the wire and live recordings.
"""

from jaxpush.camera_frames import CameraFrames
from jaxpush.io.health import Fault, HealthSettings, SensorFault, SensorFaultWarning, check_streams, clean_stream
from jaxpush.io.mitpush import (FINGER_RADIUS, data_dir, load_mitpush_arrays, mitpush_dir, mitpush_files, parse_name,
                                read_mitpush, write_mitpush_json)
from jaxpush.io import mcap, topics

__all__ = [
    "CameraFrames", "FINGER_RADIUS", "Fault", "HealthSettings", "SensorFault", "SensorFaultWarning", "check_streams",
    "clean_stream", "data_dir", "load_mitpush_arrays", "mitpush_dir", "mitpush_files", "parse_name", "read_mitpush",
    "write_mitpush_json", "mcap", "topics",
]
