"""Textures of the fitted head: the drawing's own colours and Kumadori make-up (paper §4).

* :func:`bake_drawing_texture` — projective texture mapping of a drawing onto the head's UV
  layout, with occlusion tests and a mirror fill for what the drawing does not show;
* :func:`drawing_sources` — the same rules at the vertices, for a per-vertex projective
  texture without a bake (the editor's live view);
* :func:`map_kumadori` — the multilevel RBF mapping from the face (frontal or cylindrical
  parameter coordinates) to a make-up image, fitted at feature points;
* :func:`bake_kumadori` — the make-up composited into a texture, white paper transparent.

Texture layout: row 0 of a texture is ``v = 1`` (the top of the image), as glTF and OBJ
viewers expect; texel ``(i, j)`` has its centre at ``((j + ½)/size, 1 − (i + ½)/size)``.
"""

from ._drawing import SKIN_COLOR as SKIN_COLOR
from ._drawing import DrawingTexture as DrawingTexture
from ._drawing import FaceRegion as FaceRegion
from ._drawing import bake_drawing_texture as bake_drawing_texture
from ._drawing import drawing_sources as drawing_sources
from ._drawing import face_skin_tone as face_skin_tone
from ._kumadori import OSHIROI as OSHIROI
from ._kumadori import KumadoriMap as KumadoriMap
from ._kumadori import SurfaceParameterisation as SurfaceParameterisation
from ._kumadori import bake_kumadori as bake_kumadori
from ._kumadori import cylindrical_parameterisation as cylindrical_parameterisation
from ._kumadori import frontal_parameterisation as frontal_parameterisation
from ._kumadori import map_kumadori as map_kumadori
from ._texels import TexelSurface as TexelSurface
from ._texels import texel_surface as texel_surface
from ._views import BlendedTexture as BlendedTexture
from ._views import blend_view_textures as blend_view_textures
from ._views import view_cosines as view_cosines
