# SPDX-License-Identifier: MIT
"""ROS bags as logs: ``sensor_msgs/JointState`` messages of one topic, read with the pure-Python
``rosbags`` package (no ROS installation; the optional extra ``lagrangian-gp[ros]``).

Read: ROS 1 ``.bag`` files; ROS 2 bags as their folder (with ``metadata.yaml``) or as the storage
file itself (``.db3`` for sqlite3, ``.mcap``). Each message gives one sample: its header stamp is
the time (the bag's record time when every header stamp is zero), ``position`` is q,
``velocity`` q̇ (when every message has it), ``effort`` τ, and ``name`` the joint names, by which
the samples are ordered (messages that list the joints in another order are reordered).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LogError, OptionError

__all__ = ["BAG_SUFFIXES", "JOINT_STATE", "is_bag", "read_bag", "bag_topics"]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
JOINT_STATE = ("sensor_msgs/msg/JointState", "sensor_msgs/JointState")


def is_bag(path) -> bool:
    """Whether ``path`` is a ROS bag (by its suffix, or a folder with ``metadata.yaml``)."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise OptionError(f"{path}: reading ROS bags needs the rosbags package: pip install 'lagrangian-gp[ros]' "
                          "(or pip install rosbags)") from None
    # ROS 2 sqlite3 bags may not embed their message definitions: JointState is in every store
    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _opened(path: Path):
    """The bag's reader, opened (the caller closes it); LogError for a file rosbags cannot read."""
    if not path.exists():
        raise FileNotFoundError(f"no bag at {path}")
    reader = _reader(path)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds for a damaged or foreign file
        raise LogError(f"{path}: cannot read as a ROS bag ({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    return reader


def bag_topics(path) -> dict:
    """``{topic: message type}`` of a bag."""
    reader = _opened(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _pick_topic(path, topics: dict, topic: str | None) -> str:
    js = [t for t, m in topics.items() if m in JOINT_STATE]
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    if topic is None:
        if len(js) == 1:
            return js[0]
        if not js:
            raise LogError(f"{path}: no sensor_msgs/JointState topic in the bag; its topics: {listing}")
        raise OptionError(f"{path}: the bag has {len(js)} JointState topics ({', '.join(sorted(js))}); pick one with --topic")
    if topic not in topics:
        raise LogError(f"{path}: no topic {topic!r} in the bag; its topics: {listing}")
    if topics[topic] not in JOINT_STATE:
        raise LogError(f"{path}: topic {topic!r} carries {topics[topic]}, not sensor_msgs/JointState; its topics: {listing}")
    return topic


def read_bag(path, topic: str | None = None) -> dict:
    """The JointState samples of one topic as raw log arrays ``{t, q, tau[, dq], joint_names}``
    (t in seconds from the first stamp; ``t0_s`` the first stamp itself, ``time_source``
    ``"header"`` or ``"record"``). ``topic``: default the bag's only JointState topic.

    Raises:
        FileNotFoundError; LogError for a bag without the topic or the fields, joints that change
        between messages, or stamps that repeat or go back (the message says what was found);
        OptionError when ``rosbags`` is missing or the topic is ambiguous.
    """
    path = Path(path)
    names, rows, stamps, rec = None, [], [], []
    reader = _opened(path)
    try:
        topic = _pick_topic(path, {c.topic: c.msgtype for c in reader.connections}, topic)
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, timestamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            rows.append(_sample(path, msg, names, len(rows)))
            names = names or list(msg.name)
            stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
            rec.append(int(timestamp))
    finally:
        reader.close()
    if not rows:
        raise LogError(f"{path}: topic {topic!r} has no messages")
    stamps = np.asarray(stamps, dtype=np.int64)
    source = "header"
    if not np.any(stamps):
        stamps, source = np.asarray(rec, dtype=np.int64), "record"
    d = np.diff(stamps)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        what = "repeats" if d[i] == 0 else "goes back"
        raise LogError(f"{path}: topic {topic!r}: the {source} stamp of message {i + 2} {what} "
                       f"({stamps[i + 1] / 1e9:.9f} s after {stamps[i] / 1e9:.9f} s); {int(np.sum(d <= 0))} such step(s)")
    q = np.array([r[0] for r in rows])
    out = {"t": (stamps - stamps[0]) / 1e9, "q": q, "tau": np.array([r[2] for r in rows]), "joint_names": names,
           "t0_s": stamps[0] / 1e9, "time_source": source, "topic": topic}
    if all(r[1] is not None for r in rows):
        out["dq"] = np.array([r[1] for r in rows])
    return out


def _sample(path, msg, names, k):
    """``(q, dq or None, tau)`` of message k, in the joint order of the first message."""
    n_msg = list(msg.name)
    pos, vel, eff = (np.asarray(getattr(msg, f), dtype=np.float64) for f in ("position", "velocity", "effort"))
    if not n_msg or len(pos) != len(n_msg):
        raise LogError(f"{path}: message {k + 1} has {len(n_msg)} joint names and {len(pos)} positions; "
                       "a JointState needs a name and a position per joint")
    if len(eff) != len(n_msg):
        raise LogError(f"{path}: message {k + 1} has {len(eff)} efforts for {len(n_msg)} joints; the torque τ is "
                       "the JointState's effort field, which this topic does not fill")
    if len(set(n_msg)) != len(n_msg):
        dup = sorted({n for n in n_msg if n_msg.count(n) > 1})
        raise LogError(f"{path}: message {k + 1} lists joint(s) {dup} twice")
    order = np.arange(len(n_msg))
    if names is not None and n_msg != names:
        if sorted(n_msg) != sorted(names):
            raise LogError(f"{path}: message {k + 1} has joints {n_msg}, the first message {names}; one topic must "
                           "carry the same joints in every message")
        order = np.array([n_msg.index(n) for n in names])
    v = vel[order] if len(vel) == len(n_msg) else None
    return pos[order], v, eff[order]
