"""Model-based controllers: the paper's MPC baseline (DESIGN.md section 7, docs/mpc.md).

Modules: ``kinematics`` (batched leg FK / Jacobian / IK, NumPy), ``gait`` (the crawl
schedule of the env's clock, swing trajectories, Raibert footholds), ``srb`` (the
single-rigid-body model and its QP, OSQP through qpsolvers) and ``mpc``
(:class:`MPCController`, the ``magwarp eval --controller mpc`` controller). Importing this
package imports neither warp nor qpsolvers.
"""

from __future__ import annotations

__all__ = ["MPCConfig", "MPCController"]


def __getattr__(name: str):
    if name in __all__:
        from magwarp.control import mpc

        return getattr(mpc, name)
    raise AttributeError(name)
