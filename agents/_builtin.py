"""Imports every built-in agent module so their ``@register`` decorators run."""

from agents import (
    baselines,  # noqa: F401
    ddpg,  # noqa: F401
    decision_transformer,  # noqa: F401
    i2a_ppo,  # noqa: F401
    ppo,  # noqa: F401
    sac,  # noqa: F401
)
