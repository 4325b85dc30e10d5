"""Topic names, declared once: the channels of a jaxpush MCAP log, the wire schema's topics
and a live recording's channels (``docs/log-format.md``, ``docs/wire.md``)."""

FINGERS = "/fingers"  # finger samples: position (m) and force on the finger (N), per finger
TAG = "/tag"  # tag poses of the object (x m, y m, theta rad), stamped at capture
TRUTH = "/truth"  # ground-truth poses (motion capture or the simulator)
SENSORS = (FINGERS, TAG, TRUTH)  # what a sensor feed sends

ESTIMATE_PREFIX = "/estimate/"  # an estimator's poses: ESTIMATE_PREFIX + its name
LIVE = "live"  # the live estimator's name
LIVE_ESTIMATE = ESTIMATE_PREFIX + LIVE  # the live estimator's published estimates
LIVE_TICK = "/live/tick"  # a recording's ticks (when the live loop stepped)
LIVE_COUNTED = "/live/counted"  # a recording's counted (dropped) messages
LIVE_CLOCK_JUMP = "/live/clock_jump"  # a recording's sender-clock jumps (the shift applied)

FOXGLOVE = "/foxglove"  # display topics for the Foxglove app live under this prefix
CAMERA = "/camera"  # camera frames: CAMERA + "/image" and CAMERA + "/calibration"


def estimate(name: str) -> str:
    """The topic of the estimator called ``name`` (``/estimate/window``, ``/estimate/live``, ...)."""
    return ESTIMATE_PREFIX + name


def foxglove(name: str) -> str:
    """A display topic: ``/foxglove/<name>`` (``scene``, ``tf/<frame>``, ``tag``, ...)."""
    return f"{FOXGLOVE}/{name}"
