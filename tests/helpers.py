"""Small problem builders shared by the tests."""

import jax.numpy as jnp
import numpy as np

import jaxpush
from jaxpush.sim import sticking_pushes


def short_log(shape_name="rect1", seed=0, num_pushes=2, push_ticks=40, gap_ticks=10):
    """A short synthetic pushing log (about 100 ticks per push) with ground truth."""
    shape = jaxpush.shapes.get(shape_name)
    return shape, sticking_pushes(shape, num_pushes=num_pushes, push_ticks=push_ticks, gap_ticks=gap_ticks, seed=seed)


def sticking_runs():
    """Four labelled rect1 :class:`jaxpush.Run` s of sticking pushes, 180, 150, 160 and 170 ticks."""
    out = []
    for seed, ticks in ((0, 40), (1, 25), (2, 30), (3, 35)):
        shape, log = short_log(seed=seed, num_pushes=2, push_ticks=ticks, gap_ticks=10)
        radius = float(jaxpush.Params.default(shape).finger_radius)
        m = log.measurements  # tag poses zeroed between frames, as logs hold them (the estimators ignore them)
        m = jaxpush.Measurements(np.where(np.asarray(m.vision_valid)[:, None], m.vision_pose, 0.0), m.vision_valid,
                                 m.finger_pos, m.finger_force, m.contact)
        out.append(jaxpush.Run(m, np.asarray(log.truth), np.asarray(log.t), shape, radius, name=f"sticking {seed}"))
    return out


def central_difference(f, x, eps):
    """Central-difference derivative of the scalar function ``f`` at the scalar ``x``."""
    return (float(f(x + eps)) - float(f(x - eps))) / (2 * eps)


def finite_difference(f, x, eps=1e-6):
    """Central-difference Jacobian of ``f`` (array -> array) at ``x`` in float64 NumPy."""
    x = np.asarray(x, np.float64)
    y0 = np.asarray(f(jnp.asarray(x)))
    J = np.zeros(y0.shape + x.shape)
    for idx in np.ndindex(x.shape):
        dx = np.zeros_like(x)
        dx[idx] = eps
        J[(Ellipsis,) + idx] = (np.asarray(f(jnp.asarray(x + dx))) - np.asarray(f(jnp.asarray(x - dx)))) / (2 * eps)
    return J


def linear_gaussian_log(T=40, seed=0):
    """A pushing graph that is exactly linear-Gaussian: no contact, the object stays at the
    origin in x, y (tags say so exactly) and turns in a random walk seen by noisy tags, with
    an outage. With isotropic translation noise the Gauss–Newton model is then exact.
    Returns (measurements, params)."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((T, 3))
    truth[:, 2] = np.cumsum(rng.normal(0, 0.01, T))
    vision = truth.copy()
    vision[:, 2] += rng.normal(0, 0.03, T)
    valid = np.ones(T, bool)
    valid[T // 3: T // 2] = False  # an outage
    meas = jaxpush.Measurements(vision, valid, np.zeros((T, 1, 2)), np.zeros((T, 1, 2)))
    p = jaxpush.Params.default().replace(
        vision=jaxpush.NoiseModel.from_sigmas([3e-3, 3e-3, 0.03], name="vision"),
        stationary=jaxpush.NoiseModel.from_sigmas([1e-3, 1e-3, 0.01], name="stationary"))
    return meas, p


def replace(module, **fields):
    """``module`` (an equinox Module) with ``fields`` replaced, without its constructor's checks."""
    import equinox as eqx
    for name, value in fields.items():
        module = eqx.tree_at(lambda m: getattr(m, name), module, value)
    return module


def check_json_schema(value, schema, where):
    """``value`` against a JSON Schema of the kinds the log uses (object, array, number,
    integer, string, boolean, null, oneOf, type lists)."""
    if "oneOf" in schema:
        errors = []
        for option in schema["oneOf"]:
            try:
                check_json_schema(value, option, where)
                return
            except AssertionError as error:
                errors.append(error)
        raise AssertionError(f"{where}: matches no option ({errors})")
    types = schema.get("type")
    types = [types] if isinstance(types, str) else types
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    ok = any((t == "number" and isinstance(value, (int, float)) and not isinstance(value, bool))
             or (t == "integer" and isinstance(value, int) and not isinstance(value, bool))
             or (t in kinds and isinstance(value, kinds[t])) for t in types)
    assert ok, f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            assert key in value, f"{where}: required field {key!r} missing"
        for key, item in value.items():
            assert key in props, f"{where}: field {key!r} not in the schema"
            check_json_schema(item, props[key], f"{where}.{key}")
    if isinstance(value, list):
        for i, item in enumerate(value):
            check_json_schema(item, schema["items"], f"{where}[{i}]")


def free_endpoint() -> str:
    """A ZeroMQ TCP endpoint on 127.0.0.1 at a port free a moment ago (for a server started as a process)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


# -- hand-made MCAP logs (tests/test_mcap.py, tests/test_bad_input_mcap.py) ------------------

MS = 1_000_000  # ns
RECORDING = {"shape": "rect1", "finger_radius": "0.005", "num_fingers": "1"}


def mcap_log(path, channels, metadata=None, *, encoding="json", **writer_options):
    """A hand-made log: ``channels`` {topic: (schema name, [(log ns, message dict or raw bytes)])},
    ``metadata`` {name: record, or a list of records written in turn} (default: a
    ``jaxpush.recording`` record); ``writer_options`` go to the ``mcap`` library's ``Writer``
    (e.g. ``compression``, ``index_types``)."""
    from mcap.writer import Writer

    from jaxpush.io import schemas as S

    with open(path, "wb") as stream:
        writer = Writer(stream, **writer_options)
        writer.start()
        for topic, (schema, messages) in channels.items():
            data = S.schema_bytes(schema) if schema in S.SCHEMAS else b"{}"
            cid = writer.register_channel(topic=topic, message_encoding=encoding, schema_id=writer.register_schema(
                name=schema, encoding="jsonschema", data=data))
            for log_ns, message in messages:
                body = message if isinstance(message, bytes) else S.encode(message)
                writer.add_message(cid, log_time=log_ns, data=body, publish_time=log_ns)
        for name, records in ({"jaxpush.recording": RECORDING} if metadata is None else metadata).items():
            for record in records if isinstance(records, list) else [records]:
                writer.add_metadata(name, record)
        writer.finish()
    return path


def finger_message(t_ns, x=0.0, force=None, finger=0):
    """A ``/fingers`` sample (``t_ns`` ns) with a force that varies like a live sensor's (no two alike)."""
    from jaxpush.io import schemas as S

    k = t_ns / 4e6
    force = (0.5 + 0.1 * np.sin(1.3 * k), 0.1 * np.cos(0.7 * k)) if force is None else force
    return {"timestamp": S.time(t_ns), "finger": finger, "position": {"x": x + 1e-4 * k, "y": 0.0},
            "force": S.xy(force)}  # a non-finite value is written as null


def tag_message(t_ns, frame_id="world"):
    """A ``/tag`` frame (``jaxpush.PlanarPose``) captured at ``t_ns`` ns, at the origin."""
    from jaxpush.io import schemas as S

    return {"timestamp": S.time(t_ns), "frame_id": frame_id, "x": 0.0, "y": 0.0, "theta": 0.0}


GOOD_FINGERS = ("jaxpush.FingerSample", [(k * 4 * MS, finger_message(k * 4 * MS)) for k in range(100)])
GOOD_TAGS = ("jaxpush.PlanarPose", [(k * 33 * MS + 50 * MS, tag_message(k * 33 * MS)) for k in range(12)])
