"""The posable body: anny's female body by default, SMPL-format model files, or static meshes.

Example:
    >>> from garmentsim.body import Body, named_pose
    >>> body = Body.default()
    >>> verts = body.pose("walk")
"""

from .body import LIMB_PARTS, PART_NAMES, Body, JointSpec, sample_pose
from .pose import JOINTS, LIMITS, NAMED_POSES, Pose, named_pose, slerp_rotations

__all__ = ["Body", "JOINTS", "JointSpec", "LIMB_PARTS", "LIMITS", "NAMED_POSES", "PART_NAMES", "Pose", "named_pose",
           "sample_pose", "slerp_rotations"]
