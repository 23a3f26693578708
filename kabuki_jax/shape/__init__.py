"""Shape fitting beyond the rigid head: identity prior, symmetry stereo, outline matching.

Issue 9's fidelity stage between registration and the exact multilevel RBF deformation
(Xu, Akama & Tanaka §3): a statistical identity prior fitted to the points (with the pose),
the depth that a left/right pair carries in a non-frontal view, and the drawn face outline
matched to the head's occluding contour, the hairline points slid over the skull rather
than deforming it; and one face seen in several views (a pose per
view, the points triangulated: :func:`fit_views_shape`, §5). Pure JAX functions over arrays
(jit and vmap safe), taking settings Modules and returning result Modules with an
``optimistix.RESULTS`` status.
"""

from ._head import ShapeHead as ShapeHead
from ._head import shape_head as shape_head
from ._head import vertex_normals as vertex_normals
from ._identity import IdentityFit as IdentityFit
from ._identity import IdentitySettings as IdentitySettings
from ._identity import choose_noise as choose_noise
from ._identity import fit_identity as fit_identity
from ._landmarks import IBUG68_INNER as IBUG68_INNER
from ._landmarks import IBUG68_MIRROR as IBUG68_MIRROR
from ._landmarks import IBUG68_OUTLINE as IBUG68_OUTLINE
from ._landmarks import IBUG68_PLANE as IBUG68_PLANE
from ._landmarks import LANDMARK_SPREAD as LANDMARK_SPREAD
from ._landmarks import LANDMARK_SPREAD_MIN as LANDMARK_SPREAD_MIN
from ._landmarks import LANDMARK_STD as LANDMARK_STD
from ._multiview import ViewsShape as ViewsShape
from ._multiview import fit_views_shape as fit_views_shape
from ._outline import MAX_OUTLINE_ROWS as MAX_OUTLINE_ROWS
from ._outline import OutlineConstraints as OutlineConstraints
from ._outline import OutlineMatch as OutlineMatch
from ._outline import contour_vertices as contour_vertices
from ._outline import match_outline as match_outline
from ._outline import outline_constraints as outline_constraints
from ._slide import SLIDING_POINTS as SLIDING_POINTS
from ._slide import Slid as Slid
from ._slide import SlideTable as SlideTable
from ._slide import slide_points as slide_points
from ._slide import slide_table as slide_table
from ._stereo import StereoSettings as StereoSettings
from ._stereo import SymmetricTargets as SymmetricTargets
from ._stereo import mirror_partners as mirror_partners
from ._stereo import symmetric_targets as symmetric_targets
