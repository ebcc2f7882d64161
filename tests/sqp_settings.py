"""Full-SQP option sets the SQP tests share."""

from __future__ import annotations

#: The proximal curvature on predicted-active bounds and the iteration limit full SQP had
#: before its present defaults: along the binding regime's actuating closed loops they
#: leave many steps at the iteration limit and full steps that the line search rejects.
OLDER_FULL_SQP = {"active_curvature": 1.0, "active_multiplier": 1e-6, "max_iter": 50}
