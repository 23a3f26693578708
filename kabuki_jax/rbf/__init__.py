"""The multilevel radial basis function (MRBF) engine of the paper (§3). Knows nothing about
faces: points in any dimension d, values with any number of columns k."""

from ._kernels import KERNELS as KERNELS
from ._kernels import AbstractKernel as AbstractKernel
from ._kernels import Cauchy as Cauchy
from ._kernels import FunctionKernel as FunctionKernel
from ._kernels import Gaussian as Gaussian
from ._kernels import InverseMultiquadric as InverseMultiquadric
from ._kernels import Multiquadric as Multiquadric
from ._kernels import WendlandC0 as WendlandC0
from ._kernels import WendlandC2 as WendlandC2
from ._kernels import WendlandC4 as WendlandC4
from ._kernels import resolve_kernel as resolve_kernel
from ._multilevel import MultilevelRBF as MultilevelRBF
from ._multilevel import evaluate_batch as evaluate_batch
from ._multilevel import fit_multilevel as fit_multilevel
from ._multilevel import fit_ridge as fit_ridge
from ._multilevel import initial_radii as initial_radii
from ._ridge import RIDGE_METHODS as RIDGE_METHODS
from ._ridge import RIDGE_SOLVERS as RIDGE_SOLVERS
from ._ridge import RidgeSolution as RidgeSolution
from ._ridge import design_matrix as design_matrix
from ._ridge import gcv_score as gcv_score
from ._ridge import loocv_score as loocv_score
from ._ridge import pairwise_distances as pairwise_distances
from ._ridge import ridge_solve as ridge_solve
from ._ridge import squared_distances as squared_distances
from ._tuning import TunedKernel as TunedKernel
from ._tuning import tune_kernel as tune_kernel
