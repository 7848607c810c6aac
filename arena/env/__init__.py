"""The swordfight env, a leaf: it imports MuJoCo and numpy (its PettingZoo face gymnasium and
pettingzoo, its torchrl face torch and torchrl) and nothing else of arena's.

- `arena.env.swordfight_v0`: the PettingZoo env (its docstring is the spec page), also importable
  as ``from arena import swordfight_v0``;
- `arena.env.torchrl_env`: N matches stepped per call, as a torchrl `EnvBase`;
- `arena.env.core`: the batched simulation core both faces share, with `physics`, `cameras`,
  `rewards`, and `drawing` (the shapes the match recorder draws).
"""

#: The env's import path, as `matches.match.EnvSpec` and stored tournaments name it.
ENTRY_POINT = "arena.swordfight_v0"
