"""System builders: raw matrices, rigid bodies with point contacts, the paper's examples."""

from ._block import planar_block as planar_block
from ._lever import lever_block as lever_block
from ._raw import action_from_matrices as action_from_matrices
from ._raw import from_matrices as from_matrices
from ._raw import modes_to_sliding as modes_to_sliding
from ._rigid import Body as Body
from ._rigid import contact_frame as contact_frame
from ._rigid import contact_jacobian as contact_jacobian
from ._rigid import point_jacobian as point_jacobian
from ._rigid import slide_direction_for as slide_direction_for
from ._tilt import tilt_block as tilt_block
