"""Ray, the optional cluster engine: the one place PUBA imports it from.

Ray is an extra (`pip install -e ".[ray]"`), not a dependency, so nothing imports it until a
command is asked to run on it (`puba-sweep`, `puba-data generate --ray`, `puba-aggregate
--ray`). Every such command joins a cluster the same way: `address=None` starts a local one
on this machine (or joins the one `RAY_ADDRESS` names, as `ray job submit` sets it),
`"auto"` joins the cluster `ray start` runs here, `HOST:PORT` joins that head node. A
cluster the command started is shut down when it ends; one it joined is left running.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

#: How to get Ray, for the errors of commands that need it.
INSTALL_HINT = 'pip install -e ".[ray]"   (from a PyPI install: pip install "puba[ray]")'


def add_ray_arguments(parser: Any, ray_help: str) -> None:
    """``--ray`` (with ``ray_help``) and ``--address`` on an argparse parser or group, for
    every command that can run on a cluster."""
    parser.add_argument("--ray", action="store_true", help=ray_help)
    parser.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                        help="with --ray: the cluster to join (auto: the one `ray start` runs "
                             "here; default: a local one on this machine's cores)")


class RayMissingError(RuntimeError):
    """Ray was asked for but is not installed."""


def require_ray(what: str = "this") -> Any:
    """The `ray` module, or RayMissingError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RayMissingError(f"{what} needs Ray, which is an optional extra of PUBA: "
                              f"{INSTALL_HINT}") from None
    return ray


@contextlib.contextmanager
def cluster(address: str | None = None, num_cpus: int | None = None,
            what: str = "this") -> Iterator[Any]:
    """Ray, connected: joins `address` (see the module docstring) or the cluster this process
    is already connected to; starts a local one with `num_cpus` CPUs (default: all) when
    there is none. Yields the `ray` module."""
    ray = require_ray(what)
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "configure_logging": True,
                                  "logging_level": "WARNING"}
        if address is None:
            kwargs["num_cpus"] = num_cpus
        try:
            ray.init(address=address, **kwargs)
        except ConnectionError as exc:
            raise ConnectionError(f"cannot join the Ray cluster at {address or 'RAY_ADDRESS'}:"
                                  f" {exc} (start one with `ray start --head`, or leave "
                                  f"--address out to run on this machine alone)") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """CPUs the connected cluster has (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def unwrap(exc: BaseException) -> BaseException:
    """The exception a Ray task raised, for a task error (Ray wraps it with the remote
    traceback); other exceptions as they are."""
    cause = getattr(exc, "cause", None)
    return cause if isinstance(cause, BaseException) else exc
