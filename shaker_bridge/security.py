"""Who may join the rig: run secrets, lab certificates and identities.

Every session of a run presents a user name (its identity: a node's name,
``recorder`` or ``operator``) and a password. By default each run makes fresh
random passwords and writes them, with the dictionary the listening side checks,
into a private directory (mode 0700, files 0600) that only the run's processes
read; nothing secret is put on a command line. A child process of the run gets
the path of its own credentials file in ``GRANBEAM_RIG_CREDENTIALS`` (a path, not
a secret), read once and removed from the environment at import of
``zenoh_config``.

Across hosts a lab directory made by ``granbeam rig certs DIR`` (or supplied by
the user with the same file names) holds a certificate authority, a certificate
and key per identity (common name = identity) and a password dictionary; the
router checks both (mutual TLS and user/password) and its access control lets
each identity publish or query only its own keys (``zenoh_config.router_config``).
"""

from __future__ import annotations

import datetime
import fcntl
import ipaddress
import json
import os
import secrets
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from granbeam.fmu_model.errors import GranbeamError, ParameterError

OPERATOR = "operator"  # the identity that may change the generator's settings
RECORDER = "recorder"
ROUTER = "router"
NODE_NAMES = ("generator", "amplifier", "exciter", "force_sensor", "beam", "gauges")
IDENTITIES = NODE_NAMES + (RECORDER, OPERATOR)
CREDENTIALS_ENV = "GRANBEAM_RIG_CREDENTIALS"
PASSWORDS_FILE = "passwords.txt"  # "identity:password" lines, zenoh's usrpwd dictionary
CA_FILE = "ca.pem"
CA_KEY_FILE = "ca.key"
CERT_DAYS = 365
PASSWORD_BYTES = 24  # 192 random bits


def cert_file(directory: Path, identity: str) -> Path:
    return Path(directory) / f"{identity}.pem"


def key_file(directory: Path, identity: str) -> Path:
    return Path(directory) / f"{identity}.key"


def _write_private(path: Path, data: bytes) -> None:
    """Create ``path`` readable and writable by its owner only (0600) and write ``data``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)


def check_private(path: Path, name: str) -> Path:
    """``path`` is an existing regular file (a FIFO would block its reader) and neither its
    group nor others may read or write it."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except OSError:
        raise ParameterError(name, str(path), "an existing file") from None
    if not stat.S_ISREG(mode):
        raise ParameterError(name, str(path), "a regular file (not a FIFO, device or folder)")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ParameterError(name, f"{path} (mode {stat.S_IMODE(mode):o})",
                             "a file only its owner can read (chmod 600)")
    return path


@dataclass(frozen=True)
class Credentials:
    """One identity's way into the rig: ``identity`` (zenoh user name), ``password``,
    ``dictionary`` (the usrpwd dictionary a listener checks; None = this session
    listens nowhere), and with TLS ``tls_dir`` (``ca.pem``, ``<identity>.pem``,
    ``<identity>.key``)."""

    identity: str
    password: str
    dictionary: Path | None = None
    tls_dir: Path | None = None

    def __post_init__(self) -> None:
        if not self.identity or ":" in self.identity or not self.identity.isidentifier():
            raise ParameterError("identity", self.identity, "a name of letters, digits and _")
        if len(self.password) < 16 or ":" in self.password or "\n" in self.password:
            raise ParameterError("password", "<hidden>", "16 or more characters without ':' or newline")

    def __repr__(self) -> str:  # never print a password
        return f"Credentials(identity={self.identity!r}, password=<hidden>, tls_dir={self.tls_dir!r})"

    def to_file(self, path: Path) -> Path:
        """Write these credentials to a new 0600 file (for a child process of the run)."""
        data = {"identity": self.identity, "password": self.password,
                "dictionary": str(self.dictionary) if self.dictionary else None,
                "tls_dir": str(self.tls_dir) if self.tls_dir else None}
        _write_private(Path(path), json.dumps(data).encode())
        return Path(path)

    @classmethod
    def from_file(cls, path: Path) -> Credentials:
        data = json.loads(check_private(path, CREDENTIALS_ENV).read_text())
        return cls(data["identity"], data["password"],
                   Path(data["dictionary"]) if data.get("dictionary") else None,
                   Path(data["tls_dir"]) if data.get("tls_dir") else None)


class Keyring:
    """The passwords of every identity of one rig and the dictionary file listing them.

    ``Keyring.for_run(directory)`` makes fresh random ones in ``directory`` (which must
    be private to the user); ``Keyring.from_lab(tls_dir)`` reads a lab directory's."""

    def __init__(self, passwords: dict[str, str], dictionary: Path, tls_dir: Path | None = None) -> None:
        self._passwords = dict(passwords)
        self.dictionary = Path(dictionary)
        self.tls_dir = Path(tls_dir) if tls_dir else None

    @classmethod
    def for_run(cls, directory: Path) -> Keyring:
        directory = Path(directory)
        if stat.S_IMODE(directory.stat().st_mode) & (stat.S_IRWXG | stat.S_IRWXO):
            raise ParameterError("directory", str(directory), "a directory only its owner can enter (0700)")
        passwords = {name: secrets.token_urlsafe(PASSWORD_BYTES) for name in IDENTITIES}
        dictionary = directory / PASSWORDS_FILE
        _write_private(dictionary, _dictionary_text(passwords))
        return cls(passwords, dictionary)

    @classmethod
    def from_lab(cls, tls_dir: Path) -> Keyring:
        tls_dir = Path(tls_dir)
        if not (tls_dir / CA_FILE).is_file():
            raise ParameterError("--tls", str(tls_dir), f"a directory holding {CA_FILE} "
                                 "(make one with 'granbeam rig certs DIR')")
        dictionary = check_private(tls_dir / PASSWORDS_FILE, "--tls")
        passwords = {}
        for line in dictionary.read_text().splitlines():
            name, sep, password = line.partition(":")
            if sep:
                passwords[name.strip()] = password.strip()
        return cls(passwords, dictionary, tls_dir)

    def credentials(self, identity: str) -> Credentials:
        if identity not in self._passwords:
            raise ParameterError("identity", identity, "one of " + ", ".join(sorted(self._passwords)))
        if self.tls_dir is not None:
            for path in (cert_file(self.tls_dir, identity), key_file(self.tls_dir, identity)):
                if not path.is_file():
                    raise ParameterError("--tls", str(self.tls_dir), f"a directory holding {path.name}")
        return Credentials(identity, self._passwords[identity], self.dictionary, self.tls_dir)

    @property
    def identities(self) -> tuple[str, ...]:
        return tuple(self._passwords)


def _dictionary_text(passwords: dict[str, str]) -> bytes:
    return "".join(f"{name}:{password}\n" for name, password in passwords.items()).encode()


RUN_LOCK_FILE = "owner.lock"  # held (fcntl.flock) by the run that owns the folder, while it lives


class RunDirectory(tempfile.TemporaryDirectory):
    """A run's private folder ``<prefix><pid>-<random>`` (0700) in the temporary directory,
    with ``owner.lock`` held locked by this process until ``cleanup``. A run killed with
    SIGKILL cannot remove its folder (and the 0600 password files in it); the kernel releases
    its lock, so the next run's ``remove_stale_run_folders`` can tell the folder is orphaned."""

    def __init__(self, prefix: str) -> None:
        remove_stale_run_folders(prefix)
        super().__init__(prefix=f"{prefix}{os.getpid()}-")
        os.chmod(self.name, 0o700)
        self._lock = os.open(os.path.join(self.name, RUN_LOCK_FILE),
                             os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
        fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def cleanup(self) -> None:
        try:
            super().cleanup()
        finally:
            if self._lock >= 0:
                os.close(self._lock)
                self._lock = -1


def _owner_alive(folder: Path, prefix: str) -> bool:
    """Whether the run that made ``folder`` still lives: its lock is held, or (no lock yet:
    the folder is being made) the pid in its name is a live process."""
    try:
        fd = os.open(folder / RUN_LOCK_FILE, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        pid = folder.name[len(prefix):].split("-", 1)[0]
        if not pid.isdigit():
            return True  # not a name this module made: leave it
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True  # a live run holds it
    finally:
        os.close(fd)
    return False


def remove_stale_run_folders(prefix: str = "granbeam-rig-", limit: int = 1000) -> list[Path]:
    """Remove this user's run folders (``<prefix><pid>-*`` directories, not links) whose
    owner is gone; a live run's folder is never touched. At most ``limit`` entries are
    looked at. Returns the folders removed."""
    import shutil

    removed = []
    root = Path(tempfile.gettempdir())
    try:
        entries = [entry for _, entry in zip(range(limit), os.scandir(root))]
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
            continue
        folder = Path(entry.path)
        if not _owner_alive(folder, prefix):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def private_directory(prefix: str = "granbeam-rig-") -> RunDirectory:
    """A temporary directory only its owner can enter (0700), locked by this process;
    orphaned run folders of earlier runs are removed first (``RunDirectory``)."""
    return RunDirectory(prefix)


def inherited_credentials() -> Credentials | None:
    """The credentials a parent run handed to this process (read once, then the
    variable is removed so that this process's own children do not inherit it)."""
    path = os.environ.pop(CREDENTIALS_ENV, None)
    if not path:
        return None
    try:
        return Credentials.from_file(Path(path))
    except (OSError, ValueError, KeyError) as error:
        raise GranbeamError(f"{CREDENTIALS_ENV}: cannot read the run's credentials: {error}") from None


# -- lab certificates ---------------------------------------------------------------
def make_lab(directory: Path, hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
             identities: tuple[str, ...] = IDENTITIES, days: int = CERT_DAYS) -> list[Path]:
    """Make a test certificate authority, a router certificate valid for ``hosts``, a
    client certificate per identity (common name = identity) and a password dictionary
    in ``directory`` (created 0700; keys and passwords 0600). For a lab, not production:
    the CA key is left beside the certificates. Returns the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not 1 <= days <= 3650:
        raise ParameterError("--days", days, "1 .. 3650")
    if not hosts:
        raise ParameterError("--host", hosts, "at least one host name or IP address of the router")
    directory = Path(directory)
    if directory.exists() and any(directory.iterdir()):
        raise ParameterError("DIR", str(directory), "a new or empty directory (certificates are never overwritten)")
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    now = datetime.datetime.now(datetime.timezone.utc)
    valid_from, valid_to = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(common_name: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "granbeam lab"),
                          x509.NameAttribute(NameOID.COMMON_NAME, common_name)])

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (x509.CertificateBuilder().subject_name(name("granbeam lab CA")).issuer_name(name("granbeam lab CA"))
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(valid_from).not_valid_after(valid_to)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .sign(ca_key, hashes.SHA256()))
    written = []

    def save(path: Path, data: bytes, private: bool) -> None:
        if private:
            _write_private(path, data)
        else:
            path.write_bytes(data)
        written.append(path)

    save(directory / CA_FILE, ca_cert.public_bytes(serialization.Encoding.PEM), False)
    save(directory / CA_KEY_FILE, pem_key(ca_key), True)
    alt_names = []
    for host in hosts:
        try:
            alt_names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt_names.append(x509.DNSName(host))
    for identity in (ROUTER, *identities):
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (x509.CertificateBuilder().subject_name(name(identity)).issuer_name(ca_cert.subject)
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(valid_from).not_valid_after(valid_to)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                         ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False))
        # the router's certificate names the hosts it listens on (checked by connecting nodes)
        builder = builder.add_extension(x509.SubjectAlternativeName(
            alt_names if identity == ROUTER else [x509.DNSName(identity.replace("_", "-"))]), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        save(cert_file(directory, identity), cert.public_bytes(serialization.Encoding.PEM), False)
        save(key_file(directory, identity), pem_key(key), True)
    passwords = {identity: secrets.token_urlsafe(PASSWORD_BYTES) for identity in (ROUTER, *identities)}
    save(directory / PASSWORDS_FILE, _dictionary_text(passwords), True)
    return written
