"""Shared fixtures."""

import pytest

from gym_calvin.sim.calvin_checkout import ENV_VAR


@pytest.fixture(autouse=True)
def procedural_scenes_by_default(monkeypatch):
    """A $CALVIN_ENV_PATH of the shell (it switches every env to CALVIN's own scenes) stays out of
    the tests; the ones that want a checkout pass it explicitly."""
    monkeypatch.delenv(ENV_VAR, raising=False)


@pytest.fixture(autouse=True)
def offline_cache(tmp_path, monkeypatch):
    """Voltron's weights cache is a temporary folder, and its downloads fail as without a network, unless a
    test serves one: no test fills the user's cache or reaches the internet by building a Voltron tower."""
    import urllib.error

    from lerobot_mdt import voltron_weights

    cache = tmp_path / "voltron_cache"
    monkeypatch.setattr(voltron_weights, "VOLTRON_CACHE_DIR", cache)

    def no_network(url, timeout):
        raise urllib.error.URLError(OSError(101, "Network is unreachable"))

    monkeypatch.setattr(voltron_weights.urllib.request, "urlopen", no_network)
    return cache


@pytest.fixture
def closing():
    """`closing(env)` returns env and closes it when the test ends, pass or fail."""
    opened = []

    def register(resource):
        opened.append(resource)
        return resource

    yield register
    for resource in reversed(opened):
        resource.close()


@pytest.fixture
def dataset_stub(tmp_path):
    """A directory that passes for a LeRobot dataset where only its path matters (meta/info.json)."""
    root = tmp_path / "play"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    return root


@pytest.fixture
def calvin_env(closing):
    """`calvin_env(config, n_envs=1, use_async_envs=False, suite=None, task_id=None)`: the vector env LeRobot's
    `make_task_env` builds for one task of a `CalvinEnvConfig` (its first suite's first task by default),
    closed when the test ends."""
    from lerobot.envs import make_task_env

    def make(config, n_envs=1, use_async_envs=False, suite=None, task_id=None):
        return closing(make_task_env(config, suite, task_id, n_envs=n_envs, use_async_envs=use_async_envs))

    return make


@pytest.fixture(scope="session")
def tiny_mdt_checkpoint(tmp_path_factory):
    """A saved tiny random MDT of the cpu preset (state and scene state in, CALVIN's 7 actions out), with its
    processors, as `lerobot-eval --policy.path` loads it."""
    from policy_helpers import tiny_policy

    path = tmp_path_factory.mktemp("tiny_mdt") / "pretrained_model"
    policy, pre, post = tiny_policy("cpu")
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path
