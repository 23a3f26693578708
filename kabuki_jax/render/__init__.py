"""Headless rendering: a NumPy z-buffer rasteriser for previews, figures and tests.

No GL and no display: triangles are scan-converted in vectorised NumPy, shaded with Lambert's
law (per-vertex colours or a UV texture), optionally overlaid with labelled points (OpenCV),
and written as PNG.

Conventions: model space y up, the face looks along +z, the subject's left is +x; camera space
x right, y down, z forward; image pixels origin top-left, x right, y down, pixel centres at
integer coordinates. ``orbit_camera(yaw, pitch)`` looks from
``(cos p sin y, sin p, cos p cos y)``: yaw 0 is the front view, yaw +90 shows the subject's
left side; ``view_camera("three_quarter")`` is yaw 45°.

Example
-------
>>> import trimesh
>>> from kabuki_jax import render
>>> mesh = trimesh.creation.icosphere(subdivisions=3)
>>> cam = render.view_camera("three_quarter", center=(0, 0, 0), extent=2.0, size=(256, 256))
>>> image = render.render(mesh.vertices, mesh.faces, cam, labels={"top": (0, 1, 0)})
>>> image.shape, image.dtype
((256, 256, 3), dtype('uint8'))
>>> raster = render.rasterize(mesh.vertices, mesh.faces, cam)  # depth, tri_id, bary buffers
"""

from ._camera import VIEWS as VIEWS
from ._camera import Camera as Camera
from ._camera import orbit_camera as orbit_camera
from ._camera import view_camera as view_camera
from ._labels import draw_labels as draw_labels
from ._png import save_png as save_png
from ._pose import camera_from_pose as camera_from_pose
from ._raster import Raster as Raster
from ._raster import rasterize as rasterize
from ._shade import render as render
from ._shade import vertex_normals as vertex_normals
from ._visibility import points_visible as points_visible
from ._visibility import visible_vertices as visible_vertices
