"""glTF 2.0 binary (GLB) of an animated face: named morph targets, an animation, the texture.

Written directly from the glTF 2.0 specification (Khronos): one JSON chunk and one binary
chunk. Scene graph::

    kabuki_head   (translation = pivot, FDP 7.1; rotation track = head FAPs 48–50)
      face        (the skin, teeth and tongue; translation = −pivot; weights track)
      eye_left    (translation = eyeball centre − pivot; rotation and translation tracks;
      eye_right    weights track)

Every mesh carries the rig's K morph targets in the same order, named in
``mesh.extras.targetNames`` (the convention three.js, Blender and Babylon.js read), so one
weights track drives them all and a viewer can also pose the face by blend-shape name. The
texture is embedded as PNG on a matte PBR material (metallic 0, roughness 1); the eyeballs
have their own material and drawn vertex colours (:func:`~kabuki_jax.animate.eye_colors`).
Vertices and normals are float32, indices uint32, UVs flipped to glTF's top-left origin.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np

from ..io import atomic_path
from ._animate import Animation
from ._rig import welded_normals
from ._video import eye_colors

__all__ = ["glb_bytes", "write_glb"]

_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _quaternions(rotvec: np.ndarray) -> np.ndarray:
    """(T, 3) rotation vectors → (T, 4) unit quaternions (x, y, z, w), sign-continuous."""
    theta = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    axis = np.divide(rotvec, theta, out=np.zeros_like(rotvec), where=theta > 0)
    q = np.concatenate([axis * np.sin(theta / 2), np.cos(theta / 2)], axis=-1)
    for t in range(1, len(q)):
        if q[t] @ q[t - 1] < 0:
            q[t] = -q[t]
    return q


class _Builder:
    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.blob.extend(data)
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, a: np.ndarray, kind: str, *, target=None, minmax=False) -> int:
        comp = _UINT32 if a.dtype == np.uint32 else _FLOAT
        a = np.ascontiguousarray(a, np.uint32 if comp == _UINT32 else np.float32)
        acc = {
            "bufferView": self.view(a.tobytes(), target),
            "componentType": comp,
            "count": int(a.shape[0]),
            "type": kind,
        }
        if minmax:
            flat = a.reshape(a.shape[0], -1)
            acc["min"] = [float(x) for x in flat.min(0)]
            acc["max"] = [float(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Welded unit normals; +z for a vertex no face uses (glTF wants unit length)."""
    n = welded_normals(v, f)
    n[np.linalg.norm(n, axis=1) == 0] = (0.0, 0.0, 1.0)
    return n


def glb_bytes(
    animation: Animation, *, name: str = "mie", texture: np.ndarray | None = None
) -> bytes:
    """The GLB file of ``animation`` (see the module docstring) as bytes."""
    rig = animation.rig
    tex = rig.texture if texture is None else texture
    b = _Builder()
    colors = eye_colors(rig)
    faces = np.asarray(rig.faces)
    label = np.asarray(rig.eye_label)
    pivot = np.asarray(rig.pivot, np.float64)
    # Split the vertices: the face mesh, then one mesh per eyeball (faces never straddle).
    groups = [("face", label < 0, np.zeros(3) - pivot)]
    for side, gname in ((0, "eye_left"), (1, "eye_right")):
        if (label == side).any():
            groups.append((gname, label == side, rig.eye_centres[side] - pivot))
    meshes, mesh_nodes = [], []
    for gname, sel, offset in groups:
        idx = np.flatnonzero(sel)
        remap = np.full(len(label), -1, np.int64)
        remap[idx] = np.arange(len(idx))
        f = remap[faces[sel[faces].all(axis=1)]]
        origin = pivot + offset  # the node's origin in the head frame
        v = rig.vertices[idx].astype(np.float64) - origin
        uv = rig.uvs[idx].astype(np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        attributes = {
            "POSITION": b.accessor(v, "VEC3", target=_ARRAY_BUFFER, minmax=True),
            "NORMAL": b.accessor(normals(v, f), "VEC3", target=_ARRAY_BUFFER),
        }
        is_eye = gname.startswith("eye_")
        if is_eye:  # drawn eyes (kabuki_jax.animate.eye_colors), linear RGB as glTF wants
            attributes["COLOR_0"] = b.accessor(colors[idx] ** 2.2, "VEC3", target=_ARRAY_BUFFER)
        else:
            attributes["TEXCOORD_0"] = b.accessor(uv, "VEC2", target=_ARRAY_BUFFER)
        targets = [
            {"POSITION": b.accessor(t[idx], "VEC3", target=_ARRAY_BUFFER, minmax=True)}
            for t in rig.targets
        ]
        primitive = {
            "attributes": attributes,
            "indices": b.accessor(
                f.reshape(-1).astype(np.uint32), "SCALAR", target=_ELEMENT_ARRAY_BUFFER
            ),
            "material": 1 if is_eye else 0,
            "mode": 4,
            "targets": targets,
        }
        meshes.append(
            {
                "name": gname,
                "primitives": [primitive],
                "weights": [0.0] * len(rig.target_names),
                "extras": {"targetNames": list(rig.target_names)},
            }
        )
        mesh_nodes.append(
            {"name": gname, "mesh": len(meshes) - 1, "translation": [float(x) for x in offset]}
        )
    nodes = [
        {
            "name": "kabuki_head",
            "translation": [float(x) for x in pivot],
            "children": list(range(1, 1 + len(mesh_nodes))),
        },
        *mesh_nodes,
    ]
    # Animation: one shared time input, LINEAR samplers.
    T = animation.n_frames
    times = b.accessor(animation.times.astype(np.float64), "SCALAR", minmax=True)
    samplers, channels = [], []

    def track(node: int, path: str, values: np.ndarray, kind: str) -> None:
        out = b.accessor(values, kind)
        samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    track(0, "rotation", _quaternions(animation.head_rotation), "VEC4")
    weights = np.asarray(animation.weights, np.float64).reshape(T * len(rig.target_names))
    for k, (gname, _sel, offset) in enumerate(groups):
        node = 1 + k
        track(node, "weights", weights, "SCALAR")
        if gname.startswith("eye_"):
            side = 0 if gname == "eye_left" else 1
            track(node, "rotation", _quaternions(animation.eye_rotation[:, side]), "VEC4")
            track(node, "translation", offset[None] + animation.eye_offset[:, side], "VEC3")
    doc: dict = {
        "asset": {"version": "2.0", "generator": "kabuki_jax.animate"},
        "scene": 0,
        "scenes": [{"name": "kabuki", "nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [
            {
                "name": "face",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
            },
            {
                "name": "eyes",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 0.4,
                },
            },
        ],
        "animations": [{"name": name, "samplers": samplers, "channels": channels}],
    }
    if tex is not None:
        ok, png = cv2.imencode(
            ".png", cv2.cvtColor(np.ascontiguousarray(tex[:, :, :3]), cv2.COLOR_RGB2BGR)
        )
        if not ok:
            raise ValueError("could not encode the texture as PNG")
        doc["images"] = [
            {"name": "texture", "mimeType": "image/png", "bufferView": b.view(png.tobytes())}
        ]
        doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]
        doc["textures"] = [{"sampler": 0, "source": 0}]
        doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    while len(b.blob) % 4:
        b.blob.append(0)
    doc["buffers"] = [{"byteLength": len(b.blob)}]
    doc["bufferViews"] = b.views
    doc["accessors"] = b.accessors
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(b.blob)
    return b"".join(
        [
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<I4s", len(js), b"JSON"),
            js,
            struct.pack("<I4s", len(b.blob), b"BIN\x00"),
            bytes(b.blob),
        ]
    )


def write_glb(
    path: str | Path, animation: Animation, *, name: str = "mie", texture: np.ndarray | None = None
) -> Path:
    """Write ``animation`` as a GLB (atomically). ``texture`` defaults to the rig's own."""
    data = glb_bytes(animation, name=name, texture=texture)
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return path
