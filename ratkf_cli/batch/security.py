"""TLS to a Dask scheduler: certificate files, Dask's ``Security``, clear errors."""

from __future__ import annotations

import ipaddress
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ratkf_cli.errors import ConfigError

__all__ = [
    "TlsFiles",
    "connect_error",
    "plain_tcp_warning",
    "scheduler_security",
    "tls_files",
]

_FLAGS = ("--tls-ca-file", "--tls-cert", "--tls-key")


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """PEM files of the client's side of a TLS connection to a Dask scheduler.

    Attributes:
        ca_file: the CA certificate(s) the scheduler's certificate must be signed by.
        cert: this client's certificate (signed by a CA the scheduler trusts).
        key: its private key.
    """

    ca_file: Path
    cert: Path
    key: Path


def _check_readable(what: str, path: str | Path) -> None:
    try:
        with open(path, "rb") as f:
            f.read(1)
    except FileNotFoundError as err:
        raise ConfigError(f"{what} {path}: no such file") from err
    except IsADirectoryError as err:
        raise ConfigError(f"{what} {path}: is a directory, not a PEM file") from err
    except OSError as err:
        raise ConfigError(f"{what} {path}: cannot read: {err.strerror or err}") from err


def tls_files(ca_file: Path | None, cert: Path | None, key: Path | None) -> TlsFiles | None:
    """``--tls-ca-file``, ``--tls-cert`` and ``--tls-key``: all three, or none (``None``).

    Raises:
        ConfigError: only some of them given, or a file missing or unreadable (named).
    """
    given = dict(zip(_FLAGS, (ca_file, cert, key), strict=True))
    if all(v is None for v in given.values()):
        return None
    missing = [flag for flag, value in given.items() if value is None]
    if missing:
        raise ConfigError(
            f"{' and '.join(missing)} missing: --tls-ca-file, --tls-cert and --tls-key go together"
        )
    for flag, path in given.items():
        assert path is not None
        _check_readable(flag, path)
    assert ca_file is not None and cert is not None and key is not None
    return TlsFiles(ca_file, cert, key)


def _scheme_and_host(address: str) -> tuple[str, str]:
    scheme, sep, rest = address.partition("://")
    if not sep:  # Dask's default protocol
        scheme, rest = "tcp", address
    host = rest.rsplit(":", 1)[0] if rest.count(":") == 1 or rest.startswith("[") else rest
    return scheme.lower(), host.strip("[]")


def _is_loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def plain_tcp_warning(address: str) -> str | None:
    """The warning for a ``tcp://`` scheduler that is not on this machine, else ``None``."""
    if address == "local":
        return None
    scheme, host = _scheme_and_host(address)
    if scheme != "tcp" or _is_loopback(host):
        return None
    return (
        f"{address} is plain TCP: unencrypted and unauthenticated, so anyone who can reach "
        "the port can run code on every worker and read the logs; use a tls:// scheduler "
        "with --tls-ca-file, --tls-cert and --tls-key (README, 'Many logs')"
    )


def scheduler_security(address: str, files: TlsFiles | None) -> Any:
    """Dask ``Security`` for ``address``: ``None`` for ``tcp://`` and ``local``.

    For ``tls://``: the given files, else the certificates of Dask's configuration
    (``distributed.comm.tls.ca-file``, ``distributed.comm.tls.client.cert`` and
    ``.key``, or the ``DASK_DISTRIBUTED__COMM__TLS__…`` variables), with encryption
    required; every file is checked before any connection.

    Raises:
        ConfigError: certificates for a scheduler that is not ``tls://``, a ``tls://``
            scheduler without certificates, or a configured file missing or unreadable.
    """
    scheme = "local" if address == "local" else _scheme_and_host(address)[0]
    if scheme != "tls":
        if files is not None:
            raise ConfigError(
                f"--tls-ca-file, --tls-cert and --tls-key need a tls:// scheduler, got {address!r}"
            )
        return None
    from distributed.security import Security

    if files is not None:
        return Security(
            tls_ca_file=str(files.ca_file),
            tls_client_cert=str(files.cert),
            tls_client_key=str(files.key),
            require_encryption=True,
        )
    security: Any = Security(require_encryption=True)  # fields set from __slots__
    if not security.tls_ca_file or not security.tls_client_cert:
        raise ConfigError(
            f"{address}: TLS needs certificates: --tls-ca-file, --tls-cert and --tls-key, or "
            "Dask's configuration distributed.comm.tls.ca-file, .client.cert and .client.key "
            "(DASK_DISTRIBUTED__COMM__TLS__CA_FILE, …__CLIENT__CERT, …__CLIENT__KEY)"
        )
    for what, value in (
        ("distributed.comm.tls.ca-file", security.tls_ca_file),
        ("distributed.comm.tls.client.cert", security.tls_client_cert),
        ("distributed.comm.tls.client.key", security.tls_client_key),
    ):
        if value and "\n" not in value:  # Dask also takes the PEM text itself
            _check_readable(what, value)
    return security


def _ssl_cause(err: BaseException) -> ssl.SSLError | None:
    seen: set[int] = set()
    current: BaseException | None = err
    while current is not None and id(current) not in seen:
        if isinstance(current, ssl.SSLError):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def connect_error(address: str, err: BaseException) -> str:
    """One line saying why the connection to the scheduler failed."""
    cause = _ssl_cause(err)
    if isinstance(cause, ssl.SSLCertVerificationError):
        return (
            f"TLS handshake with Dask scheduler {address} failed: {cause.verify_message} "
            "(the scheduler's certificate must be signed by --tls-ca-file and valid)"
        )
    # a plain-TCP Dask server answers with its own handshake: the TLS client reads it as
    # a bad record, or (when that answer is already buffered) tornado cannot start TLS
    if (cause is not None and "WRONG_VERSION_NUMBER" in str(cause)) or (
        cause is None and "cannot convert to SSL" in str(err)
    ):
        return f"TLS handshake with Dask scheduler {address} failed: it does not speak TLS"
    if cause is not None:
        reason = cause.reason or str(cause)
        return (
            f"TLS handshake with Dask scheduler {address} failed: {reason} (the scheduler "
            "rejected this client's certificate, or they share no protocol version)"
        )
    text = " ".join(str(err).split()) or type(err).__name__
    if address.lower().startswith("tls://") and "TLS" in text:
        return f"TLS handshake with Dask scheduler {address} failed: {text}"
    return f"cannot reach Dask scheduler {address!r}: {text}"
