"""Shape fitting beyond the rigid head: identity prior, symmetry stereo, outline matching.

Issue 9's fidelity stage between registration and the exact multilevel RBF deformation
(Xu, Akama & Tanaka §3): a statistical identity prior fitted to the points (with the pose),
the depth that a left/right pair carries in a non-frontal view, and the drawn face outline
matched to the head's occluding contour. Pure JAX functions over arrays (jit and vmap safe),
taking settings Modules and returning result Modules with an ``optimistix.RESULTS`` status.
"""

from ._landmarks import IBUG68_INNER as IBUG68_INNER
from ._landmarks import IBUG68_MIRROR as IBUG68_MIRROR
from ._landmarks import IBUG68_OUTLINE as IBUG68_OUTLINE
from ._landmarks import IBUG68_PLANE as IBUG68_PLANE
