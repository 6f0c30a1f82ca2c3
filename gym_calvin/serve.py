"""CALVIN served to policies in other processes or venvs, through LeRobot's env server.

    python -m gym_calvin.serve --env.task=long_horizon --env.obs_type=state [--listen=tcp/0.0.0.0:7448]
    lerobot-eval --policy.path=... --env.type=calvin --env.task=long_horizon --env.obs_type=state \
        --env.server.endpoint=tcp/127.0.0.1:7448

The policy's side needs LeRobot and the `calvin` env type (this distribution), not PyBullet's
simulation running there. `--env.*` are the `calvin` env type's own options, the same on both sides
(the client checks the server's settings against its own); the server builds CALVIN's own scenes
from a calvin_env checkout with `--env.calvin_env_path`. `--listen` is the zenoh endpoint the server
listens on; it serves deployment "calvin", the env type's name, which the client asks for by default.
LeRobot's `lerobot-env-server` itself does not load plugins, so it cannot serve
`--sim.type=calvin`; this command installs the integration, then runs LeRobot's `EnvServer`. Needs
LeRobot's `remote` extra (`pip install 'lerobot_env_calvin[server]'`).
"""

import signal
import threading
from dataclasses import dataclass, field

import draccus
from lerobot.env_server import EnvServer, EnvServerConfig
from lerobot.sim import SimSettings
from lerobot.transport import ZenohConfig
from lerobot.utils.utils import init_logging

from gym_calvin.env_config import CalvinEnvConfig

DEPLOYMENT = "calvin"  # what the client asks for by default: its env type's name


@dataclass
class CalvinServerConfig:
    env: CalvinEnvConfig = field(default_factory=CalvinEnvConfig)
    listen: str = "tcp/127.0.0.1:7448"  # zenoh endpoint to listen on; tcp/0.0.0.0:7448 for other machines
    max_envs: int = 32  # most envs one session may run
    max_sessions: int = 1  # most sessions open at once


def serve(config: CalvinServerConfig, stop: threading.Event | None = None) -> None:
    """Serve `config.env` until `stop` is set, or SIGINT / SIGTERM in the main thread."""
    server_config = EnvServerConfig(
        sim=SimSettings(**config.env.sim_settings()),
        deployment=DEPLOYMENT,
        zenoh=ZenohConfig(listen_endpoints=[config.listen]),
        max_envs=config.max_envs,
        max_sessions=config.max_sessions,
    )
    stop = stop or threading.Event()
    server = EnvServer(server_config)
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.serve(should_stop=stop.is_set)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


@draccus.wrap()
def main(config: CalvinServerConfig) -> None:
    init_logging()
    serve(config)


if __name__ == "__main__":
    main()
