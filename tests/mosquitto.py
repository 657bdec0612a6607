"""A real Mosquitto broker for tests and benches: 127.0.0.1 on free ports, a password file, a self-signed certificate, persistence; started, killed and restarted on the same ports."""
from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

USER, PASSWORD = "seagr", "venue-test-password"


def free_port() -> int:
    """A TCP port nobody listens on at 127.0.0.1 (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def available() -> str | None:
    """Why Mosquitto cannot be used here, or None."""
    for tool in ("mosquitto", "mosquitto_passwd", "openssl"):
        if shutil.which(tool) is None and not Path(f"/usr/sbin/{tool}").exists():
            return f"{tool} is not installed (make setup installs mosquitto)"
    return None


def _tool(name: str) -> str:
    """A tool's path (mosquitto lives in /usr/sbin, not always on PATH)."""
    return shutil.which(name) or f"/usr/sbin/{name}"


class Broker:
    """One mosquitto process with a generated configuration in folder: plain port with login, TLS port with login."""

    def __init__(self, folder: Path, auth: bool = True, tls: bool = True) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "data").mkdir(exist_ok=True)
        self.port, self.tls_port = free_port(), (free_port() if tls else None)
        self.password_file = folder / "password.txt"
        self.password_file.write_text(PASSWORD + "\n")
        self.password_file.chmod(0o600)
        lines = ["per_listener_settings false", "user root" if _is_root() else "",
                 "persistence true", f"persistence_location {folder / 'data'}/",
                 "autosave_interval 1", "max_queued_messages 0",
                 f"log_dest file {folder / 'mosquitto.log'}", f"listener {self.port} 127.0.0.1"]
        if auth:
            subprocess.run([_tool("mosquitto_passwd"), "-b", "-c", str(folder / "passwd"), USER, PASSWORD],
                           check=True, capture_output=True)
            lines += ["allow_anonymous false", f"password_file {folder / 'passwd'}"]
        else:
            lines += ["allow_anonymous true"]
        if tls:
            self.ca = folder / "cert.pem"
            subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                            "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                            "-keyout", str(folder / "key.pem"), "-out", str(self.ca)], check=True, capture_output=True)
            lines += [f"listener {self.tls_port} 127.0.0.1", f"certfile {self.ca}", f"keyfile {folder / 'key.pem'}"]
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text("\n".join(x for x in lines if x) + "\n")
        self.proc: subprocess.Popen | None = None
        self.start()

    @property
    def url(self) -> str:
        """The plain listener."""
        return f"mqtt://127.0.0.1:{self.port}"

    @property
    def tls_url(self) -> str:
        """The TLS listener."""
        return f"mqtts://127.0.0.1:{self.tls_port}"

    def start(self) -> None:
        """Start mosquitto and wait until it accepts connections."""
        self.proc = subprocess.Popen([_tool("mosquitto"), "-c", str(self.conf)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {self.proc.stderr.read().decode(errors='replace')}"
                                   f"{(self.folder / 'mosquitto.log').read_text(errors='replace') if (self.folder / 'mosquitto.log').exists() else ''}")
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not listen within 10 s")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """End the broker (SIGKILL by default: no goodbye to anyone)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(10)
        self.proc = None

    def restart(self, sig: int = signal.SIGKILL, down_s: float = 0.0) -> None:
        """Kill, stay away down_s, start again on the same ports."""
        self.kill(sig)
        time.sleep(down_s)
        self.start()

    def cpu_s(self) -> float:
        """CPU seconds (user + system) the broker process has used."""
        assert self.proc is not None
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        import os
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        """Stop the broker."""
        self.kill(signal.SIGTERM)


def _is_root() -> bool:
    """Whether tests run as root (mosquitto would drop to user mosquitto, who cannot read the test's folder)."""
    import os
    return os.geteuid() == 0
