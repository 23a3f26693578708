"""The embedded demo input: Kabuki drawings and Kumadori sheets the project draws itself.

`draw_kabuki` draws the demo actor (`demo_face`: the generic head with a strong, stage-ready
face) in the manner of an ukiyo-e actor print, front, profile or three-quarter, together with
the exact MPEG-4 feature points the drawing shows and the true pose and 3D face, so that the
whole pipeline can be run, and checked, without any user input. `draw_kumadori` draws the
matching make-up pattern alone, frontal (sujiguma) or as a cylindrical cloth imprint
(oshiguma), with its feature points. `write_demo_inputs` writes the set to a directory.

Example
-------
>>> from kabuki_jax import demo
>>> d = demo.draw_kabuki("front", size=(150, 200))
>>> d.image.shape, d.points.view
((200, 150, 3), 'front')
"""

from ._actor import DEMO_SHAPE_WEIGHTS as DEMO_SHAPE_WEIGHTS
from ._actor import demo_face as demo_face
from ._drawing import DRAWING_VIEWS as DRAWING_VIEWS
from ._drawing import DemoDrawing as DemoDrawing
from ._drawing import draw_kabuki as draw_kabuki
from ._files import write_demo_inputs as write_demo_inputs
from ._kumadori import KUMADORI_POINTS as KUMADORI_POINTS
from ._kumadori import KUMADORI_STYLES as KUMADORI_STYLES
from ._kumadori import DemoMakeup as DemoMakeup
from ._kumadori import draw_kumadori as draw_kumadori
