"""Estimating live, from a robot's sensors as they arrive.

- :mod:`jaxpush.live.estimator`: :class:`LiveEstimator` (samples in from any thread, one
  :class:`Estimate` per 100 Hz tick, exact delay compensation for late tag frames);
- :mod:`jaxpush.live.server`: :class:`~jaxpush.live.server.Server`, the estimator behind ZeroMQ
  sockets (``jaxpush serve``; needs ``jaxpush[live]``);
- :mod:`jaxpush.live.wire`: the wire schema those sockets carry (``docs/wire.md``);
- :mod:`jaxpush.live.replay`: a log played into a server in real time (``jaxpush replay``;
  needs ``jaxpush[live]``);
- :mod:`jaxpush.live.recording`: a session recorded to MCAP as it runs, and re-run from it;
- :mod:`jaxpush.live.view`: the estimate in the Foxglove app (needs ``jaxpush[view]``).

``import jaxpush.live`` loads only the estimator; the modules with optional dependencies are
imported by name and say which extra to install when it is missing.
"""

from jaxpush.live.estimator import Estimate, LiveEstimator, timing_summary, warm_up

__all__ = ["Estimate", "LiveEstimator", "timing_summary", "warm_up"]
