"""jaxscore: differentiable robustness scores for quasi-static contact-rich manipulation.

Hou & Mason, "Criteria for Maintaining Desired Contacts for Quasi-Static Systems"
(IROS 2019). Single-instance functions; batch with ``jax.vmap``.
"""

from . import builders as builders
from . import io as io
from . import sweeps as sweeps
from ._batch import batch_nominal as batch_nominal
from ._batch import batch_scores as batch_scores
from ._batch import sharded_map as sharded_map
from ._linalg import rank_rtol as rank_rtol
from ._nominal import force_equalities as force_equalities
from ._nominal import natural_constraint as natural_constraint
from ._nominal import nominal as nominal
from ._nominal import nominal_forces as nominal_forces
from ._nominal import nominal_velocity as nominal_velocity
from ._scores import crash_score as crash_score
from ._scores import engage_score as engage_score
from ._scores import evaluate as evaluate
from ._scores import local_velocity_command as local_velocity_command
from ._scores import scores as scores
from ._scores import slide_score as slide_score
from ._scores import slide_score_literal as slide_score_literal
from ._scores import local_velocity_commands as local_velocity_commands
from ._scores import stick_score as stick_score
from ._types import Action as Action
from ._types import ContactSystem as ContactSystem
from ._types import Nominal as Nominal
from ._types import Scores as Scores
from ._validate import validate_action as validate_action
from ._validate import validate_system as validate_system

__version__ = "0.1.0"
