"""The functional core: trajectory, planners, crane physics, estimator, controller, control law, metrics.

Deterministic code with time passed in (s): no asyncio, no bus, no files, no clocks.
"""
