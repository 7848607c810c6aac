"""Tournament entrants' names: a checkpoint plays under its run's name, algorithm and steps
(`arena.training.rundir.checkpoint_name`); names that clash are errors that say how to name
them."""

from __future__ import annotations

from typer.testing import CliRunner

from leaderboard.store import Store


def test_checkpoints_play_under_their_run_s_name_and_clashing_names_are_errors(tmp_path):
    import agents
    from arena.cli import app
    from arena.env import swordfight_v0
    from arena.training.rundir import checkpoint_name

    env = swordfight_v0.parallel_env()
    still = agents.make("still", env.observation_space("red"), env.action_space("red"))
    still.steps = 640
    a = agents.save(still, tmp_path / "runs" / "a" / "checkpoints" / "latest.pt")
    b = agents.save(still, tmp_path / "runs" / "b" / "checkpoints" / "latest.pt")
    own = agents.save(still, tmp_path / "runs" / "still" / "pool" / "snap_000000640.pt")
    loose = agents.save(still, tmp_path / "champ.pt")
    assert [checkpoint_name(p) for p in (a, b, own, loose)] == [
        "a-still@640",
        "b-still@640",
        "still@640",  # the run is named after its algorithm
        "champ-still@640",
    ]
    assert checkpoint_name(tmp_path / "missing.pt") is None

    runner = CliRunner()
    base = ["tournament", "--games", "1", "--max-steps", "10", "--workers", "1"]
    base += ["--db", str(tmp_path / "t.db")]
    res = runner.invoke(app, [*base, "-e", str(a), "-e", str(b), "-e", f"mine={loose}"])
    assert res.exit_code == 0, res.output
    with Store(tmp_path / "t.db") as store:
        assert {p.name for p in store.players()} == {"a-still@640", "b-still@640", "mine"}

    res = runner.invoke(app, [*base, "-e", str(a), "-e", str(a), "-e", "random"])
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert "a-still@640: entrants 1 and 2 have the same name" in text
    assert f"name them apart as NAME=REF, e.g. a-still@640_2={a}" in text
