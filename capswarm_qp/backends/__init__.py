"""Backends solve a :class:`~capswarm_qp.step.StepProblem`; they never build one."""
