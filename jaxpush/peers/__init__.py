"""Peers to check jaxpush against: the same factor graph built independently.

- :mod:`jaxpush.peers.numpy_factors`: every factor kind's residual and Jacobians in NumPy;
- :mod:`jaxpush.peers.gtsam_graph`: those as a GTSAM factor graph (needs ``gtsam``, in the
  ``bench`` and ``test`` extras; not imported by ``import jaxpush``).
"""
