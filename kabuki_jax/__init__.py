"""kabuki_jax: 3D faces from ukiyo-e Kabuki drawings, on a multilevel RBF engine in JAX.

Follows Xu, Akama & Tanaka, "3D Face Modeling from Ancient Kabuki Drawings": register a
generic MPEG-4 head to feature points clicked on a drawing, deform it with a multilevel RBF
network until the points are met exactly, and map the drawing and Kumadori make-up onto it.
"""

from . import animate as animate
from . import batch as batch
from . import camera as camera
from . import face as face
from . import io as io
from . import rbf as rbf
from . import register as register
from . import render as render
from . import shape as shape
from .batch import BatchItem as BatchItem
from .batch import KabukiViewWarning as KabukiViewWarning
from .batch import fit_drawings as fit_drawings
from .batch import iter_fit_drawings as iter_fit_drawings
from .camera import Orthographic as Orthographic
from .camera import Perspective as Perspective
from .deform import Deformation as Deformation
from .deform import DeformationSettings as DeformationSettings
from .deform import deform_arrays as deform_arrays
from .face import DEFAULT_HEAD as DEFAULT_HEAD
from .face import load_head as load_head
from .multiview import MultiViewFit as MultiViewFit
from .multiview import fit_views as fit_views
from .pipeline import DEFAULT as DEFAULT
from .pipeline import FaceFit as FaceFit
from .pipeline import FitError as FitError
from .pipeline import FitResult as FitResult
from .pipeline import KumadoriInput as KumadoriInput
from .pipeline import TextureSettings as TextureSettings
from .pipeline import fit_drawing as fit_drawing
from .register import L2 as L2
from .register import Cauchy as Cauchy
from .register import Huber as Huber
from .register import RegistrationSettings as RegistrationSettings
from .shape import IdentitySettings as IdentitySettings

__version__ = "0.1.0"
from .export import export_fit as export_fit


def __getattr__(name: str):
    # `kj.widgets` on first use: anywidget is only needed in notebooks.
    if name == "widgets":
        import importlib

        return importlib.import_module(".widgets", __name__)
    raise AttributeError(f"module 'kabuki_jax' has no attribute {name!r}")
