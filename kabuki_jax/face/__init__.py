"""The generic MPEG-4 head model and its feature-point table."""

from ._model import DEFAULT_HEAD as DEFAULT_HEAD
from ._model import HEADS as HEADS
from ._model import FaceModel as FaceModel
from ._model import IdentityBasis as IdentityBasis
from ._model import load_head as load_head
from .fdp import FDP_TABLE as FDP_TABLE
from .fdp import IBUG68_TO_MPEG4 as IBUG68_TO_MPEG4
from .fdp import FDPInfo as FDPInfo
from .fdp import fdp_group as fdp_group
from .fdp import fdp_names as fdp_names
from .fdp import mirror_name as mirror_name
from .fdp import validate_fdp_name as validate_fdp_name
