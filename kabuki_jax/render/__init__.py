"""Headless rendering: a NumPy z-buffer rasteriser for previews, figures and tests."""

from ._camera import VIEWS as VIEWS
from ._camera import Camera as Camera
from ._camera import orbit_camera as orbit_camera
from ._camera import view_camera as view_camera
from ._labels import draw_labels as draw_labels
from ._png import save_png as save_png
from ._raster import Raster as Raster
from ._raster import rasterize as rasterize
from ._shade import render as render
from ._shade import vertex_normals as vertex_normals
from ._visibility import visible_vertices as visible_vertices
