"""The config codec: coercion once from annotations, unknown keys and bad values named."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from agents.codec import from_dict, merge, parse_overrides, read_toml, to_dict, to_toml
from agents.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    rate: float = 0.5
    sizes: tuple[int, ...] = (64, 64)


@dataclass(frozen=True)
class Outer:
    name: str = "a"
    steps: int = 10
    limit: int | None = None
    mode: Literal["fast", "slow"] = "fast"
    flag: bool = False
    extra: dict = field(default_factory=dict)
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self):
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")


def test_types_are_coerced_once_from_the_annotations():
    cfg = from_dict(Outer, {"steps": 3.0, "inner": {"rate": 1, "sizes": [8, 8]}, "limit": 4})
    assert cfg.steps == 3 and isinstance(cfg.steps, int)
    assert cfg.inner == Inner(rate=1.0, sizes=(8, 8)) and isinstance(cfg.inner.rate, float)
    assert cfg.limit == 4 and from_dict(Outer, {"limit": None}).limit is None


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"stpes": 1}, r"\['stpes'\]"),
        ({"inner": {"rat": 1}}, r"inner\.rat"),
        ({"steps": "abc"}, r"steps: expected int, got 'abc'"),
        ({"steps": 1.5}, r"steps: expected int"),
        ({"flag": 1}, r"flag: expected bool"),
        ({"mode": "medium"}, r"mode: expected one of \['fast', 'slow'\]"),
        ({"inner": 3}, r"inner: expected a table"),
        ({"inner": {"sizes": [1, "x"]}}, r"inner\.sizes\[1\]: expected int"),
        ({"steps": -1}, r"steps must be >= 0"),
    ],
)
def test_bad_input_names_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(Outer, data)


def test_toml_round_trip(tmp_path):
    cfg = Outer(name='x "y"', steps=7, extra={"k": 1.5}, inner=Inner(sizes=(3,)))
    path = tmp_path / "c.toml"
    path.write_text(to_toml(to_dict(cfg)))
    assert from_dict(Outer, read_toml(path)) == cfg


def test_overrides_and_merge():
    over = parse_overrides(["inner.rate=0.1", "name=abc", "inner.sizes=[1, 2]", "flag=true"])
    assert over == {"inner": {"rate": 0.1, "sizes": [1, 2]}, "name": "abc", "flag": True}
    merged = merge({"inner": {"rate": 0.9, "sizes": [5]}, "steps": 2}, over)
    assert from_dict(Outer, merged) == Outer(
        name="abc", steps=2, flag=True, inner=Inner(0.1, (1, 2))
    )
    # an empty table replaces: the one way to clear a table-valued field on --resume
    assert merge({"extra": {"k": 1.5}, "steps": 2}, parse_overrides(["extra={}"])) == {
        "extra": {},
        "steps": 2,
    }
    assert merge({"extra": {"k": 1.5}}, parse_overrides(["extra={j = 2}"])) == {
        "extra": {"k": 1.5, "j": 2}
    }
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["steps"])
    with pytest.raises(ConfigError, match="a value and a table"):
        parse_overrides(["steps=3", "steps.x=4"])


def test_unreadable_toml_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = = 3")
    with pytest.raises(ConfigError, match="bad.toml"):
        read_toml(bad)
    with pytest.raises(ConfigError, match="missing.toml"):
        read_toml(tmp_path / "missing.toml")
