"""The paper's controller side: hybrid image Jacobians, their linear parameterizations, controllers.

Nothing here imports MuJoCo: it works on measurements ``(q, dq, y, y_f, dy_f, t)``.
"""
