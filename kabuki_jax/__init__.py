"""kabuki_jax: 3D faces from ukiyo-e Kabuki drawings, on a multilevel RBF engine in JAX.

Follows Xu, Akama & Tanaka, "3D Face Modeling from Ancient Kabuki Drawings".
"""

from . import face as face
from . import rbf as rbf

__version__ = "0.1.0"
