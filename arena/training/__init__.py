"""Self-play and training: the learner's view of N matches with the opponent pool inside
(`selfplay`), the trainer and its run directory (`trainer`), and evaluation games
(`evaluation`). Reaches the env through `arena.env`; the agents through their contract."""
