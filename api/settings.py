"""Service settings from the environment (pydantic-settings), and the bind rule that depends on them."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class ApiSettings(BaseSettings):
    """Everything the service reads from its environment; every variable is prefixed `FASMC_API_`."""

    model_config = SettingsConfigDict(env_prefix="FASMC_API_", extra="ignore")

    token: SecretStr | None = Field(None, description="bearer token required on mutating routes when set")
    db_path: Path = Field(Path("runs/fasmc-hil.sqlite3"), description="SQLite file holding the run records")
    runs_dir: Path = Field(Path("runs"), description="directory under which each run gets its own directory")
    host: str = Field("127.0.0.1", min_length=1)
    port: int = Field(8000, ge=0, le=65_535)
    max_body_bytes: int = Field(64 * 1024, ge=1024, le=16 * 1024 * 1024, description="larger bodies get 413")
    stream_max_rate_hz: float = Field(50.0, gt=0.0, le=1_000.0, description="telemetry rate cap of /stream")
    stop_grace_s: float = Field(15.0, gt=0.0, le=600.0, description="wait for workers at service shutdown")

    @property
    def token_value(self) -> str | None:
        """The configured token, or None when the variable is unset or empty."""
        return self.token.get_secret_value() or None if self.token is not None else None


def is_loopback_host(host: str) -> bool:
    """True for `localhost` and loopback IP literals; any other name or address counts as reachable from outside."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind_allowed(host: str, token: str | None) -> None:
    """Refuse a non-loopback bind without a token: anyone on the network could otherwise drive the rig."""
    if not is_loopback_host(host) and not token:
        raise ValueError(f"refusing to bind to non-loopback address {host!r} without FASMC_API_TOKEN set")
