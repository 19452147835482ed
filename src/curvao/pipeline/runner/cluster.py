"""The dask client of the sweep and of the Sec. 4 scenarios: a LocalCluster or a scheduler.

A LocalCluster here listens on 127.0.0.1 only: scheduler, nannies, workers and the
dashboard (on a free port; with ``None`` distributed still binds its routes to 8787 and
warns when a second Snakemake job holds it). It has one single-threaded worker process
per core (one BLAS/FFT thread each), and the scheduler's chatter kept out of the log.

An existing cluster is reached at ``sweep.scheduler_address`` (or
``DASK_SCHEDULER_ADDRESS``). A dask scheduler runs whatever a connecting client sends,
as the user who started its workers, so a cluster spread over machines should speak TLS
(``tls://`` addresses, every process holding a certificate of the cluster's own CA):
:func:`client_security` builds the client's :class:`distributed.Security` from
``sweep.security`` or from dask's ``distributed.comm.tls`` settings (the
``DASK_DISTRIBUTED__COMM__TLS__*`` environment variables), refuses a ``tls://`` address
without certificates and certificates with a plain address, and :func:`make_client`
warns when it connects in plain TCP to a scheduler beyond this machine.

Its workers are started *without* dask's default ``MALLOC_TRIM_THRESHOLD_=65536``.
That setting switches off glibc's adaptive mmap threshold, so every array of 128 KiB
or more is a fresh ``mmap`` whose pages fault in on first touch: the closed loop's
per-iteration vectors (150 KB at the paper's size) made a worker 13 % slower than
the same code in a plain process (2.63 against 2.33 ms per loop iteration, measured
with ``curvao.bench``'s sweep task at l = 0.6 m). The loop's hot path allocates no
such arrays, but NumPy temporaries elsewhere still would.

The cluster's housekeeping is also slowed down (:data:`QUIET`). By default the parent
process (scheduler, nannies, client) wakes every 20 ms to check its event loop, every
100 ms to read each worker's memory, every 500 ms for system statistics, and each
worker samples its task thread's stack every 10 ms for the dashboard's profile page.
On a 2-core machine whose two workers run long tasks, that parent took 6-7.5 % of a
core (1.2-2.1 % with :data:`QUIET`), and in three alternating pairs of runs (two
workers, one l = 0.7 m sweep task each, 700 iterations) the workers ran 6-18 % faster
with it (Xeon at 2.0 GHz; 131-154 against 153-164 loop-iterations per second per
worker). The dashboard still works, without its profile page.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import ssl
from pathlib import Path
from typing import TYPE_CHECKING

from curvao.config.messages import ConfigError

if TYPE_CHECKING:
    from distributed import Client, LocalCluster, Security

    from curvao.config.settings import Settings, TlsFiles

log = logging.getLogger(__name__)

QUIET = {
    "distributed.worker.profile.enabled": False,  # stack sampling every 10 ms
    "distributed.admin.tick.interval": "1s",  # event-loop check, default 20 ms
    "distributed.admin.system-monitor.interval": "5s",  # default 500 ms
    "distributed.worker.memory.monitor-interval": "2s",  # nanny's memory check, 100 ms
    "distributed.scheduler.work-stealing-interval": "1s",  # default 100 ms; tasks last minutes
}
"""dask settings of the LocalCluster (see the module docstring); its workers run long
tasks, so housekeeping every second or so is enough."""

LOOPBACK = "127.0.0.1"

#: Seconds a client waits for the scheduler of ``sweep.scheduler_address`` to answer.
CONNECT_TIMEOUT_S = 60.0
"""The only address a LocalCluster of :func:`make_client` listens on."""

TLS_SCHEMES = ("tls", "wss")
"""dask address schemes whose connections are encrypted and authenticated."""

SECURITY_KEYS = ("ca_file", "cert_file", "key_file")
"""Keys of ``sweep.security``: the cluster's CA certificate, the client's certificate
and its private key (PEM files)."""

DASK_TLS = {
    "tls_ca_file": "distributed.comm.tls.ca-file",
    "tls_client_cert": "distributed.comm.tls.client.cert",
    "tls_client_key": "distributed.comm.tls.client.key",
}
"""dask configuration keys read when ``sweep.security`` is null, by
:class:`distributed.Security` field (the key may also sit in the certificate file)."""


def dask_env_name(key: str) -> str:
    """The environment variable dask reads for a configuration key, e.g.
    ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE`` for ``distributed.comm.tls.ca-file``."""
    return "DASK_" + key.upper().replace(".", "__").replace("-", "_")


def scheduler_address(settings: Settings) -> str | None:
    """Address of the dask scheduler to use: ``sweep.scheduler_address``, else
    ``DASK_SCHEDULER_ADDRESS``, else None (a LocalCluster)."""
    return settings.sweep.scheduler_address or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


def _scheme_and_host(address: str) -> tuple[str, str | None]:
    """The scheme of a dask address (tcp if it has none) and its host (None if it has none)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    scheme, location = parse_address(address)
    if scheme == "inproc":
        return scheme, None
    try:
        host, _ = parse_host_port(location)
    except ValueError:
        host = location
    return scheme, host


def is_local(address: str) -> bool:
    """Whether a dask address stays on this machine (loopback or in-process)."""
    scheme, host = _scheme_and_host(address)
    if scheme == "inproc" or host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost
        return False


def check_scheme(address: str, security: Security | None) -> None:
    """Refuse an address and certificates that do not go together.

    Raises
    ------
    ConfigError
        For a ``tls://`` (or ``wss://``) address without certificates, or certificates
        with an address that would not use them (``tcp://``).
    """
    scheme, _ = _scheme_and_host(address)
    if scheme in TLS_SCHEMES and security is None:
        env = ", ".join(dask_env_name(key) for key in DASK_TLS.values())
        raise ConfigError(
            f"the dask scheduler address {address!r} (sweep.scheduler_address or "
            "DASK_SCHEDULER_ADDRESS) asks for TLS but no certificates are configured: set "
            f"sweep.security {{{', '.join(SECURITY_KEYS)}}}, or the environment variables "
            f"{env}"
        )
    if scheme not in TLS_SCHEMES and security is not None:
        raise ConfigError(
            f"TLS certificates are configured but the dask scheduler address {address!r} "
            f"is {scheme}://, which would not use them: write the scheduler's tls:// address"
        )


def _from_config(files: TlsFiles) -> tuple[dict, str]:
    paths = [str(Path(getattr(files, key)).expanduser()) for key in SECURITY_KEYS]
    return dict(zip(DASK_TLS, paths, strict=True)), "sweep.security." + "/".join(SECURITY_KEYS)


def _from_dask_config() -> tuple[dict, str] | None:
    import dask
    import distributed  # noqa: F401  (loads distributed's configuration defaults)

    fields = {field: dask.config.get(key, None) for field, key in DASK_TLS.items()}
    if not any(fields.values()):
        return None
    needed = ("tls_ca_file", "tls_client_cert")
    missing = [DASK_TLS[field] for field in needed if not fields[field]]
    if missing:
        raise ConfigError(
            "dask's TLS configuration is incomplete: "
            + ", ".join(f"{key} ({dask_env_name(key)})" for key in missing)
            + " not set (or use sweep.security)"
        )
    names = [f"{key} ({dask_env_name(key)})" for field, key in DASK_TLS.items() if fields[field]]
    return fields, ", ".join(names)


def client_security(settings: Settings, address: str | None) -> Security | None:
    """The :class:`distributed.Security` of a client of the scheduler at ``address``.

    Parameters
    ----------
    settings : Settings
        The configuration; ``sweep.security`` (``{ca_file, cert_file, key_file}`` or null).
    address : str or None
        Scheduler address (None: a LocalCluster, which needs no certificates).

    Returns
    -------
    distributed.Security or None
        From ``sweep.security`` if set, else from dask's ``distributed.comm.tls``
        settings (``ca-file``, ``client.cert``, ``client.key``; the environment variables
        ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``, ``..._CLIENT__CERT``,
        ``..._CLIENT__KEY``), encryption required; None where neither gives certificates
        or for a LocalCluster.

    Raises
    ------
    ConfigError
        Before any connection: a ``tls://`` address without certificates, certificates
        with a ``tcp://`` address, dask's settings giving a CA without a client
        certificate (or the reverse), or files that cannot be read as a certificate
        chain and matching key.
    """
    if not address:
        return None
    files = settings.sweep.security
    found = _from_config(files) if files else _from_dask_config()
    if found is None:
        check_scheme(address, None)
        return None
    from distributed import Security

    fields, source = found
    security = Security(require_encryption=True, **fields)
    check_scheme(address, security)
    try:
        security.get_connection_args("client")  # reads the CA, certificate and key
    except (OSError, ssl.SSLError) as err:
        raise ConfigError(
            f"{source}: cannot load the CA certificate, the certificate and its key "
            f"({type(err).__name__}: {err})"
        ) from None
    return security


def scheduler_settings(settings: Settings) -> tuple[str | None, Security | None]:
    """The scheduler address (:func:`scheduler_address`) and the client's security
    (:func:`client_security`) of a stage's dask tasks; (None, None) for a LocalCluster.
    Call it before any computation: it raises :class:`ConfigError` for bad TLS settings."""
    address = scheduler_address(settings)
    return address, client_security(settings, address)


def make_client(
    n_workers: int, address: str | None = None, security: Security | None = None
) -> tuple[Client, LocalCluster | None]:
    """A dask client: on the scheduler at ``address``, else on a new LocalCluster.

    Parameters
    ----------
    n_workers : int
        Worker processes of the LocalCluster (one thread each).
    address : str, optional
        Scheduler address of an existing cluster (its workers are used as they are).
    security : distributed.Security, optional
        The client's certificates for a ``tls://`` address (:func:`client_security`).

    Returns
    -------
    client : distributed.Client
    cluster : distributed.LocalCluster or None
        The cluster to close after the client (None on an existing scheduler).

    Raises
    ------
    ConfigError
        If ``address`` and ``security`` do not go together (:func:`check_scheme`), or no
        scheduler answers at ``address`` within :data:`CONNECT_TIMEOUT_S`.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    for name in list(logging.root.manager.loggerDict):
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.WARNING)
    if address:
        check_scheme(address, security)
        if security is None and not is_local(address):
            log.warning(
                "the dask scheduler at %s is reached without TLS: anyone who can connect to "
                "it can run code as the user of its workers (see README, 'Running on a "
                "cluster', for a tls:// cluster and sweep.security)",
                address,
            )
        log.info("using the dask scheduler at %s", address)
        try:
            return Client(address, security=security, timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError) as err:
            raise ConfigError(
                f"config key 'sweep.scheduler_address' (or DASK_SCHEDULER_ADDRESS): no dask "
                f"scheduler answered at {address!r} within {CONNECT_TIMEOUT_S:g} s "
                f"({type(err).__name__}: {err}); start it there, or leave the key null for "
                "a cluster on this machine"
            ) from None
    # None unsets a variable of the nanny's pre-spawn environment (see module docstring);
    # the nannies hand the settings in force here to the worker processes they start
    settings = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None, **QUIET}
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            host=LOOPBACK,  # scheduler, nannies and workers
            dashboard_address=f"{LOOPBACK}:0",
            worker_dashboard_address=None,
            silence_logs=logging.WARNING,
        )
    log.info("LocalCluster dashboard (on this machine only): %s", cluster.dashboard_link)
    return Client(cluster), cluster
