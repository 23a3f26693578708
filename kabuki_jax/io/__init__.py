"""Files at the edges: feature points, images, JSON and atomic output.

Everything a user passes in is checked here; a problem raises `KabukiInputError` (a
``ValueError``) with a one-line message that starts with the offending file. Everything
written goes through a temporary file and an atomic rename, and a run's outputs can be staged
so that a failure leaves the output directory as it was. What one input file may hold is
bounded (the ``MAX_*`` limits below, listed in the README's "Limits"), so that reading any
file costs bounded time and memory.
"""

from ._atomic import StagedOutputs as StagedOutputs
from ._atomic import atomic_path as atomic_path
from ._atomic import atomic_write_bytes as atomic_write_bytes
from ._atomic import atomic_write_text as atomic_write_text
from ._atomic import prepare_output_dir as prepare_output_dir
from ._atomic import staged_outputs as staged_outputs
from ._errors import KabukiInputError as KabukiInputError
from ._errors import MissingInputError as MissingInputError
from ._errors import OutputExistsError as OutputExistsError
from ._errors import quoted as quoted
from ._images import check_max_pixels as check_max_pixels
from ._images import read_image as read_image
from ._images import write_image as write_image
from ._json import write_json as write_json
from ._limits import COLLINEAR_RTOL as COLLINEAR_RTOL
from ._limits import MAX_COORDINATE as MAX_COORDINATE
from ._limits import MAX_IMAGE_PIXELS as MAX_IMAGE_PIXELS
from ._limits import MAX_JSON_CONTAINERS as MAX_JSON_CONTAINERS
from ._limits import MAX_JSON_DEPTH as MAX_JSON_DEPTH
from ._limits import MAX_NAME_LENGTH as MAX_NAME_LENGTH
from ._limits import MAX_NUMBER_LENGTH as MAX_NUMBER_LENGTH
from ._limits import MAX_OUTLINE_POINTS as MAX_OUTLINE_POINTS
from ._limits import MAX_PIXELS_CEILING as MAX_PIXELS_CEILING
from ._limits import MAX_POINTS as MAX_POINTS
from ._limits import MAX_POINTS_FILE_BYTES as MAX_POINTS_FILE_BYTES
from ._limits import MAX_VERTEX_INDEX as MAX_VERTEX_INDEX
from ._points import VIEWS as VIEWS
from ._points import ExtraPoint as ExtraPoint
from ._points import FeaturePoints as FeaturePoints
from ._points import check_degenerate as check_degenerate
from ._points import read_points as read_points
from ._points import write_points as write_points
