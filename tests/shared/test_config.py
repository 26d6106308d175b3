from dataclasses import dataclass, field

import pytest

from shared import keys
from shared.config import ConfigError, ServiceConfig, load_config


@dataclass
class DemoConfig(ServiceConfig):
    rate_hz: float = field(default=100.0, metadata={"help": "publish rate"})
    primitive: str = field(default="jab", metadata={"help": "primitive", "positional": True})
    names: list[str] = field(default_factory=list, metadata={"help": "names"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate_hz <= 0:
            raise ConfigError("rate_hz must be > 0")


def test_precedence_defaults_file_env_flags(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text('rate-hz = 50\nrobot = "filebot"\nnames = ["a", "b"]\n')
    env = {"ARES_RATE_HZ": "75", "ARES_CONNECT": "tcp/127.0.0.1:9000,tcp/127.0.0.1:9001"}
    cfg = load_config(DemoConfig, ["hook", "--config", str(cfg_file), "--rate-hz", "200"], env=env)
    assert cfg.rate_hz == 200.0 and cfg.robot == "filebot" and cfg.names == ["a", "b"] and cfg.primitive == "hook"
    assert cfg.connect == ["tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001"]
    cfg = load_config(DemoConfig, ["--config", str(cfg_file)], env=env)
    assert cfg.rate_hz == 75.0 and cfg.primitive == "jab"
    assert load_config(DemoConfig, [], env={}).connect == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize(
    "argv, env, toml, message",
    [
        (["--rate-hz", "-1"], {}, None, "rate_hz must be > 0"),
        (["--mode", "satellite"], {}, None, "mode must be peer"),
        ([], {"ARES_RATE_HZ": "fast"}, None, "ARES_RATE_HZ"),
        ([], {}, "speed = 3\n", "unknown setting 'speed'"),
        ([], {}, "rate_hz = [", "invalid TOML"),
        (["--connect", "localhost"], {}, None, "must look like"),
    ],
)
def test_bad_config_is_a_clear_usage_error(tmp_path, capsys, argv, env, toml, message):
    if toml is not None:
        path = tmp_path / "bad.toml"
        path.write_text(toml)
        argv = [*argv, "--config", str(path)]
    with pytest.raises(SystemExit) as info:
        load_config(DemoConfig, argv, env=env)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_keys_table():
    assert keys.joint_states("ares") == "robot/ares/joint_states"
    assert keys.recognition("mocap", "boxer", "jab") == "recognition/mocap/boxer/jab"
    assert keys.stream_of("mocap/boxer/joint_states") == ("mocap", "boxer")
    with pytest.raises(ValueError, match="robot id"):
        keys.joint_states("a/b")
    with pytest.raises(ValueError, match="not a joint_states key"):
        keys.stream_of("robot/ares/events")
