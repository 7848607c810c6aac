"""Imports every built-in agent module so their ``@register`` decorators run."""

from agents import baselines  # noqa: F401
from agents import ppo  # noqa: F401
