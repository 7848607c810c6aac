"""Hyper-parameter search for any registered agent (`arena tune`): an Optuna study over the
agent's declared ranges (`space`), trials that train and score a configuration (`objective`),
the study's storage and workers (`study`), the re-evaluation of the best configurations over
fresh seeds (`reevaluation`), and what is written at the end (`report`); `tune` ties them up.
"""
