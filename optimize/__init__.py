"""optimize: gradient-based search for robust HFVC actions (issue #4), and baselines.

Single-instance functions; batch with ``jax.vmap`` (or :func:`search_batch`).

* :func:`make_problem` -- system + goal ``G v = b_G`` -> :class:`ActionProblem`;
* the chart :class:`ActionParams` <-> ``Action``: :func:`params_to_action`,
  :func:`params_from_action`, :func:`random_params`;
* :func:`objective` ``(params, problem, weights)`` with :class:`Weights`;
* :func:`solve` ``(problem, init_params, ...)`` -> :class:`Solution` (status in
  :class:`RESULTS`), the optax-style :func:`make_solver`, :func:`default_solver`
  and :func:`fast_solver` (both L-BFGS);
* :func:`search` / :func:`search_batch`: restarts x systems, best per system
  (``search_batch`` steps every (system, restart) pair as a lane of a fixed-width
  pool, so a batch doesn't wait for its slowest solve: ``optimize/_lanes.py``);
* baselines :func:`hs` and :func:`ochs`; force QP :func:`optimize.force.force_command`
  and margin LP :func:`optimize.force.margin_force_command`;
* :func:`forces_infeasible`: whether a problem's desired contact modes provably admit
  no action with every engaging and sticking score positive (the bound
  :func:`optimize.force.force_margin_bound`, kept in :class:`ActionProblem`; status
  ``RESULTS.forces_infeasible``, and :func:`search` skips the solves);
* trajectories (issue #6): :func:`make_trajectory`, :func:`refine_actions`,
  :func:`refine_plan` and their ``_batch`` forms (docs/trajectory.md).
"""

from ._frames import ActionParams as ActionParams
from ._frames import params_from_action as params_from_action
from ._frames import params_to_action as params_to_action
from ._frames import random_params as random_params
from ._objective import Weights as Weights
from ._objective import crash_surrogate as crash_surrogate
from ._objective import objective as objective
from ._solve import MESSAGES as MESSAGES
from ._solve import RESULTS as RESULTS
from ._solve import Solution as Solution
from ._solve import Solver as Solver
from ._solve import default_solver as default_solver
from ._solve import fast_solver as fast_solver
from ._solve import make_solver as make_solver
from ._solve import solve as solve
from .baselines import hs as hs
from .baselines import ochs as ochs
from .goal import ActionProblem as ActionProblem
from .goal import forces_infeasible as forces_infeasible
from .goal import goal_inclusion as goal_inclusion
from .goal import make_problem as make_problem
from .goal import with_slide_contacts as with_slide_contacts
from .search import search as search
from .search import search_batch as search_batch
from . import trajectory as trajectory
from ._trajectory_plan import refine_plan as refine_plan
from ._trajectory_plan import refine_plan_batch as refine_plan_batch
from .trajectory import TrajectoryWeights as TrajectoryWeights
from .trajectory import make_trajectory as make_trajectory
from .trajectory import refine_actions as refine_actions
from .trajectory import refine_actions_batch as refine_actions_batch
