"""What an FMU archive must be before anything in it is extracted, parsed or loaded.

An FMU is a zip archive holding XML and a shared library: a crafted one can hold a
member that climbs out of the extraction folder (``../``), a member that inflates to
gigabytes, a modelDescription.xml with a DTD (an entity-expansion bomb, an external
entity that reads a local file), a "binary" that is not a shared library. ``inspect``
refuses each of these from the zip's directory and the XML's first bytes, before any
extraction; ``extract`` then streams each member with a cap on what it may inflate to
(the directory's sizes can lie). Loading the binary is running code: ``granbeam fmu
check`` does it in a child process (``reference_check.check_in_child``).
"""

from __future__ import annotations

import re
import shutil
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree

from ..errors import GranbeamError

MAX_MEMBERS = 10_000  # files in one FMU (granbeam's hold about 20)
MAX_MEMBER_BYTES = 256 * 2**20  # one member, inflated (granbeam's binary is about 0.1 MB)
MAX_TOTAL_BYTES = 512 * 2**20  # all members, inflated
MAX_DESCRIPTION_BYTES = 16 * 2**20  # modelDescription.xml
PLATFORM = "linux64"
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,199}")
_DTD = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


class FmuArchiveError(GranbeamError, ValueError):
    """The file is not an FMU this process will unpack or load; the message says why."""


@dataclass(frozen=True)
class ArchiveInfo:
    """What ``inspect`` read: the co-simulation ``model_identifier``, the path of its
    linux64 ``binary`` inside the archive, and the FMI version."""

    model_identifier: str
    binary: str
    fmi_version: str


def _member_name(name: str) -> str | None:
    """Why ``name`` may not be extracted, or None."""
    path = PurePosixPath(name)
    if "\\" in name or ":" in name or "\x00" in name:
        return "a backslash, colon or NUL in its name"
    if path.is_absolute():
        return "an absolute path"
    if ".." in path.parts:
        return "a '..' that climbs out of the extraction folder"
    return None


def inspect(path: str | Path) -> ArchiveInfo:
    """Check the FMU at ``path`` without extracting it; ``FmuArchiveError`` names the first
    problem (one line)."""
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as error:
        raise FmuArchiveError(f"{path}: not an FMU (an FMU is a zip archive: {error})") from None
    with archive:
        members = archive.infolist()
        if len(members) > MAX_MEMBERS:
            raise FmuArchiveError(f"{path}: {len(members)} files in the archive, more than the {MAX_MEMBERS} "
                                  "an FMU may hold")
        total = 0
        for info in members:
            why = _member_name(info.filename)
            if why is not None:
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} has {why}; refused")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} is a symbolic link; refused")
            if info.file_size > MAX_MEMBER_BYTES:
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} inflates to {info.file_size} bytes, "
                                      f"more than the {MAX_MEMBER_BYTES} an FMU's file may hold")
            total += info.file_size
        if total > MAX_TOTAL_BYTES:
            raise FmuArchiveError(f"{path}: the archive inflates to {total} bytes, more than the "
                                  f"{MAX_TOTAL_BYTES} an FMU may hold")
        names = {info.filename for info in members}
        if "modelDescription.xml" not in names:
            raise FmuArchiveError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
        description = _read_capped(archive, "modelDescription.xml", MAX_DESCRIPTION_BYTES, path)
        fmi_version, identifier = _description(description, path)
        binary = f"binaries/{PLATFORM}/{identifier}.so"
        if binary not in names:
            raise FmuArchiveError(f"{path}: no {PLATFORM} binary ({binary} is not in the archive)")
        head = _read_capped(archive, binary, MAX_MEMBER_BYTES, path, head=4)
        if head != b"\x7fELF":
            raise FmuArchiveError(f"{path}: {binary} is not an ELF shared library (it starts with {head!r})")
    return ArchiveInfo(model_identifier=identifier, binary=binary, fmi_version=fmi_version)


def _read_capped(archive: zipfile.ZipFile, name: str, cap: int, path: Path, head: int | None = None) -> bytes:
    """A member's bytes (or its first ``head``), refused past ``cap`` whatever the directory says."""
    try:
        with archive.open(name) as member:
            if head is not None:
                return member.read(head)
            data = member.read(cap + 1)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError) as error:
        raise FmuArchiveError(f"{path}: {name} cannot be read from the archive ({error})") from None
    if len(data) > cap:
        raise FmuArchiveError(f"{path}: {name} inflates past {cap} bytes; refused")
    return data


def _description(data: bytes, path: Path) -> tuple[str, str]:
    """(fmiVersion, co-simulation modelIdentifier) of modelDescription.xml. A DTD is refused
    before parsing: an FMU needs none, and with one the parser would expand entities
    (a billion-laughs bomb) or name external files. The file must be UTF-8, as FMI requires: in
    another encoding (UTF-16, say) a declaration would not show in the bytes searched."""
    head = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    if not head.lstrip(b" \t\r\n").startswith(b"<") or b"\x00" in data:
        raise FmuArchiveError(f"{path}: modelDescription.xml is not UTF-8 XML (FMI requires UTF-8); refused")
    if _DTD.search(data):
        raise FmuArchiveError(f"{path}: modelDescription.xml has a DOCTYPE or ENTITY declaration (an FMU "
                              "needs none; entities can expand without bound or read local files); refused")
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as error:
        raise FmuArchiveError(f"{path}: modelDescription.xml is not well-formed XML ({error})") from None
    if root.tag != "fmiModelDescription":
        raise FmuArchiveError(f"{path}: modelDescription.xml has root <{root.tag[:40]}>, not <fmiModelDescription>")
    version = root.get("fmiVersion", "")
    if version != "2.0":
        raise FmuArchiveError(f"{path}: an FMI {version[:20]} FMU (fmiVersion {version[:20]!r}); granbeam fmu check "
                              "takes FMI 2.0 FMUs (validate an FMI 3.0 FMU with fmpy or FMU Manipulation Toolbox)")
    cosim = root.find("CoSimulation")
    if cosim is None:
        raise FmuArchiveError(f"{path}: not a co-simulation FMU (no <CoSimulation> in modelDescription.xml)")
    identifier = cosim.get("modelIdentifier", "")
    if not _IDENTIFIER.fullmatch(identifier):
        raise FmuArchiveError(f"{path}: modelIdentifier {identifier[:60]!r} is not a C identifier "
                              "(it names the binary)")
    return version, identifier


def extract(path: str | Path, directory: str | Path) -> Path:
    """Unpack the FMU at ``path`` (``inspect``-ed first) into ``directory`` (created), each
    member streamed with the cap of its declared size and ``MAX_MEMBER_BYTES``; returns
    ``directory``. A member that inflates past its declared size is refused."""
    path, directory = Path(path), Path(directory)
    inspect(path)
    directory.mkdir(parents=True, exist_ok=True)
    root = directory.resolve()
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            target = (root / info.filename).resolve()
            if root != target and root not in target.parents:
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} lands outside the folder; refused")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            cap = min(info.file_size, MAX_MEMBER_BYTES)
            written = 0
            try:
                with archive.open(info) as source, open(target, "xb") as sink:
                    while chunk := source.read(min(1 << 20, cap + 1 - written)):
                        written += len(chunk)
                        if written > cap:
                            raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} inflates past its "
                                                  f"declared {info.file_size} bytes; refused")
                        sink.write(chunk)
            except (zipfile.BadZipFile, EOFError, NotImplementedError) as error:
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} is damaged ({error})") from None
            except FileExistsError:
                raise FmuArchiveError(f"{path}: member {info.filename[:100]!r} appears twice; refused") from None
    return directory


def remove(directory: str | Path) -> None:
    shutil.rmtree(directory, ignore_errors=True)
