"""Foxglove's well-known message types as JSON: the schemas and the message builders.

Foxglove decodes a JSON-encoded MCAP channel whose schema encoding is ``jsonschema`` and
whose schema *name* is a well-known type (``foxglove.FrameTransforms``,
``foxglove.PoseInFrame``, ``foxglove.PosesInFrame``, ``foxglove.Odometry``,
``foxglove.SceneUpdate``) as that type: the name picks the renderer, the schema text
describes the fields for the message-path editor. The schemas below are written here for
the fields this package writes, with Foxglove's field names (snake case, as in its
published JSON schemas); every message a builder returns has every field those published
schemas require (a SceneEntity, for one, lists all eight primitive arrays, empty or not).

Conventions converted: quaternions go from the package's ``(w, x, y, z)`` to Foxglove's
``{x, y, z, w}``; times are integer nanoseconds, written as ``{sec, nsec}``. Numbers are
written as Python's ``repr`` of the float64 (``json``), so they read back exactly; JSON has
no NaN, and a builder given one refuses it (``json.dumps(allow_nan=False)``) rather than
write a file the viewer cannot parse.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from graph_estimation.numerics.rotations import matrix_to_quat_wxyz

Json = dict[str, Any]

NS_PER_S = 1_000_000_000

_NUMBER: Json = {"type": "number"}
_INTEGER: Json = {"type": "integer"}
_STRING: Json = {"type": "string"}
_BOOLEAN: Json = {"type": "boolean"}


def _object(title: str, **properties: Json) -> Json:
    return {"title": title, "type": "object", "properties": properties,
            "required": list(properties)}


def _array(items: Json, length: int | None = None) -> Json:
    schema: Json = {"type": "array", "items": items}
    if length is not None:
        schema.update(minItems=length, maxItems=length)
    return schema


_TIME = _object("time", sec=_INTEGER, nsec=_INTEGER)
_DURATION = _object("duration", sec=_INTEGER, nsec=_INTEGER)
_VECTOR3 = _object("foxglove.Vector3", x=_NUMBER, y=_NUMBER, z=_NUMBER)
_QUATERNION = _object("foxglove.Quaternion", x=_NUMBER, y=_NUMBER, z=_NUMBER, w=_NUMBER)
_POSE = _object("foxglove.Pose", position=_VECTOR3, orientation=_QUATERNION)
_COLOR = _object("foxglove.Color", r=_NUMBER, g=_NUMBER, b=_NUMBER, a=_NUMBER)
_SPHERE = _object("foxglove.SpherePrimitive", pose=_POSE, size=_VECTOR3, color=_COLOR)
_ARROW = _object("foxglove.ArrowPrimitive", pose=_POSE, shaft_length=_NUMBER,
                 shaft_diameter=_NUMBER, head_length=_NUMBER, head_diameter=_NUMBER,
                 color=_COLOR)
_KEY_VALUE = _object("foxglove.KeyValuePair", key=_STRING, value=_STRING)
_UNUSED = _array({"type": "object"})
"""A primitive array this package leaves empty (cubes, cylinders, lines, ...)."""

_SCENE_ENTITY = _object(
    "foxglove.SceneEntity", timestamp=_TIME, frame_id=_STRING, id=_STRING,
    lifetime=_DURATION, frame_locked=_BOOLEAN, metadata=_array(_KEY_VALUE),
    arrows=_array(_ARROW), cubes=_UNUSED, spheres=_array(_SPHERE), cylinders=_UNUSED,
    lines=_UNUSED, triangles=_UNUSED, texts=_UNUSED, models=_UNUSED)
_DELETION = _object("foxglove.SceneEntityDeletion", timestamp=_TIME, type=_INTEGER, id=_STRING)
_FRAME_TRANSFORM = _object("foxglove.FrameTransform", timestamp=_TIME, parent_frame_id=_STRING,
                           child_frame_id=_STRING, translation=_VECTOR3, rotation=_QUATERNION)

_ODOMETRY = _object("foxglove.Odometry", timestamp=_TIME, frame_id=_STRING,
                    body_frame_id=_STRING, pose=_POSE, linear_velocity=_VECTOR3,
                    pose_covariance=_array(_NUMBER, 36))
_ODOMETRY["required"] = ["timestamp", "frame_id", "body_frame_id", "pose"]

SCHEMAS: Mapping[str, Json] = {
    "foxglove.FrameTransforms": _object("foxglove.FrameTransforms",
                                        transforms=_array(_FRAME_TRANSFORM)),
    "foxglove.PoseInFrame": _object("foxglove.PoseInFrame", timestamp=_TIME, frame_id=_STRING,
                                    pose=_POSE),
    "foxglove.PosesInFrame": _object("foxglove.PosesInFrame", timestamp=_TIME,
                                     frame_id=_STRING, poses=_array(_POSE)),
    "foxglove.Odometry": _ODOMETRY,
    "foxglove.SceneUpdate": _object("foxglove.SceneUpdate", deletions=_array(_DELETION),
                                    entities=_array(_SCENE_ENTITY)),
    "graph_estimation.BaseSigma": _object(
        "graph_estimation.BaseSigma", timestamp=_TIME, frame_id=_STRING,
        position_m=_VECTOR3, rotation_rad=_VECTOR3, velocity_m_s=_VECTOR3),
    "graph_estimation.Contacts": _object(
        "graph_estimation.Contacts", timestamp=_TIME,
        feet=_array(_object("graph_estimation.FootContact", frame_id=_STRING,
                            in_contact=_BOOLEAN, normal_force_n=_NUMBER))),
}
"""Schema name -> JSON schema, for every message type the viewer file holds."""


def schema_bytes(name: str) -> bytes:
    """The JSON schema of ``name`` as the bytes of an MCAP schema record."""
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()


def encode(message: Json) -> bytes:
    """A message as JSON bytes; a NaN or infinity anywhere is refused (ValueError)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def time(t_ns: int) -> Json:
    """A Foxglove time ``{sec, nsec}`` from integer nanoseconds (>= 0)."""
    sec, nsec = divmod(int(t_ns), NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def vector3(v: Sequence[float] | np.ndarray) -> Json:
    """``{x, y, z}`` from a 3-vector."""
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def quaternion(quat_wxyz: Sequence[float] | np.ndarray) -> Json:
    """Foxglove's ``{x, y, z, w}`` from the package's ``(w, x, y, z)``."""
    w, x, y, z = (float(c) for c in quat_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def pose(position_m: np.ndarray, quat_wxyz: np.ndarray) -> Json:
    """A ``foxglove.Pose``: position [m] and orientation."""
    return {"position": vector3(position_m), "orientation": quaternion(quat_wxyz)}


def pose_of_rotation(position_m: np.ndarray, rotation: np.ndarray) -> Json:
    """A ``foxglove.Pose`` from a position and a rotation matrix."""
    return pose(position_m, matrix_to_quat_wxyz(rotation))


def color(rgb: Sequence[float], alpha: float) -> Json:
    """A ``foxglove.Color``, components in [0, 1]."""
    return {"r": float(rgb[0]), "g": float(rgb[1]), "b": float(rgb[2]), "a": float(alpha)}


def frame_transform(t_ns: int, parent: str, child: str, position_m: np.ndarray,
                    quat_wxyz: np.ndarray) -> Json:
    """A ``foxglove.FrameTransform``: the pose of ``child`` in ``parent``."""
    return {"timestamp": time(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vector3(position_m), "rotation": quaternion(quat_wxyz)}


def sphere(pose_: Json, diameters_m: Sequence[float] | np.ndarray, rgba: Json) -> Json:
    """A ``foxglove.SpherePrimitive``: an ellipsoid of the given diameters along the pose's axes."""
    return {"pose": pose_, "size": vector3(diameters_m), "color": rgba}


def arrow(origin_m: np.ndarray, vector: np.ndarray, length_m: float, rgba: Json) -> Json:
    """A ``foxglove.ArrowPrimitive`` from ``origin_m`` along ``vector``, ``length_m`` long.

    Foxglove's arrow points along the +x axis of its pose; the orientation is the shortest
    rotation taking x̂ to û = v/|v|: ``q = normalise(1 + x̂·û, x̂ × û)`` = ``(1 + u_x, 0,
    -u_z, u_y)``, and a half turn about z when û = -x̂. A quarter of the length is the head.
    """
    u = np.asarray(vector, dtype=float) / np.linalg.norm(vector)
    q = np.array([1.0 + u[0], 0.0, -u[2], u[1]])
    norm = np.linalg.norm(q)
    q = q / norm if norm > 1e-9 else np.array([0.0, 0.0, 0.0, 1.0])
    return {"pose": pose(origin_m, q), "shaft_length": 0.75 * length_m,
            "shaft_diameter": 0.02, "head_length": 0.25 * length_m, "head_diameter": 0.04,
            "color": rgba}


def scene_entity(t_ns: int, frame_id: str, entity_id: str, *, spheres: Sequence[Json] = (),
                 arrows: Sequence[Json] = (), frame_locked: bool = False) -> Json:
    """A ``foxglove.SceneEntity`` that stays until replaced or deleted (zero lifetime)."""
    return {"timestamp": time(t_ns), "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked, "metadata": [],
            "arrows": list(arrows), "cubes": [], "spheres": list(spheres), "cylinders": [],
            "lines": [], "triangles": [], "texts": [], "models": []}


def scene_update(t_ns: int, entities: Sequence[Json] = (), deleted_ids: Sequence[str] = ()
                 ) -> Json:
    """A ``foxglove.SceneUpdate``: add or replace ``entities``, delete ``deleted_ids``."""
    deletions = [{"timestamp": time(t_ns), "type": 0, "id": entity_id}  # 0: MATCHING_ID
                 for entity_id in deleted_ids]
    return {"deletions": deletions, "entities": list(entities)}
