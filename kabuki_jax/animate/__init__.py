"""Animating a reconstructed face: MPEG-4 FAPs, blend-shape transfer, glTF morph targets.

The paper chose an MPEG-4 head so that the fitted face is animatable "automatically after
deformation" (Xu, Akama & Tanaka, §1). :func:`build_rig` carries the generic head's blend
shapes onto a fitted face and fits, with the same multilevel RBF engine, a corrective field
for every feature point a FAP moves; :func:`animate` drives it by FAP values (``.fap``,
JSON, :func:`mie_sequence`) or blend-shape weights (an ARKit CSV), and :func:`write_glb`,
:func:`write_gif` and :func:`write_mp4` write the result. The FAP mapping is tabled in
``docs/animation.md``.

Example
-------
>>> import kabuki_jax as kj
>>> from kabuki_jax import animate as ka
>>> rig = ka.build_rig(kj.load_head(), kj.load_head().vertices)  # doctest: +SKIP
>>> anim = kj.animate(rig, ka.mie_sequence())                     # doctest: +SKIP
>>> anim.vertices.shape                                           # doctest: +SKIP
(75, 5021, 3)
"""

from ._animate import Animation as Animation
from ._animate import animate as animate
from ._animate import fap_weights as fap_weights
from ._animate import rotation_matrices as rotation_matrices
from ._faps import FAP_TABLE as FAP_TABLE
from ._faps import N_FAPS as N_FAPS
from ._faps import FAPInfo as FAPInfo
from ._faps import fap_number as fap_number
from ._files import ANIMATION_FILES as ANIMATION_FILES
from ._files import RIG_FILE as RIG_FILE
from ._files import animation_files as animation_files
from ._files import load_fit_dir as load_fit_dir
from ._files import write_animation as write_animation
from ._gltf import glb_bytes as glb_bytes
from ._gltf import write_glb as write_glb
from ._mie import mie_sequence as mie_sequence
from ._names import canonical_name as canonical_name
from ._rig import Rig as Rig
from ._rig import build_rig as build_rig
from ._rig import face_fapu as face_fapu
from ._rig import read_rig as read_rig
from ._rig import rig_from_fit as rig_from_fit
from ._rig import write_rig as write_rig
from ._sequence import FapSequence as FapSequence
from ._sequence import WeightSequence as WeightSequence
from ._sequence import read_arkit_csv as read_arkit_csv
from ._sequence import read_fap as read_fap
from ._sequence import read_fap_json as read_fap_json
from ._sequence import read_sequence as read_sequence
from ._sequence import write_fap as write_fap
from ._video import mp4_available as mp4_available
from ._video import render_frames as render_frames
from ._video import write_gif as write_gif
from ._video import write_mp4 as write_mp4


def _make_callable() -> None:
    # `kj.animate(fit, faps)` is the notebook entry point, and `kabuki_jax.animate` is also
    # this package: the module is made callable so that both spellings hold.
    import sys
    import types

    class _AnimateModule(types.ModuleType):
        def __call__(self, fit, sequence):
            return animate(fit, sequence)

    sys.modules[__name__].__class__ = _AnimateModule


_make_callable()
del _make_callable
