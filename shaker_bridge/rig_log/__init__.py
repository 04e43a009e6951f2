"""The rig log format (MCAP, profile ``granbeam-rig/2``): one writer, one reader, the
schemas, salvage (docs/logs.md).

- ``schemas``: the ``.proto`` of sample blocks and level changes (embedded in every log),
  profile name and version;
- ``codec``: SampleBlock bytes <-> arrays (float64, float32, delta-coded ADC counts);
- ``channels``: each channel's coding and preview from the scene;
- ``mcap_file``: MCAP records written (lanes, definitions in every chunk) and scanned
  (damage skipped and counted);
- ``writer.RigLogWriter``, ``reader.read_run``, ``salvage.salvage``.
"""

from .codec import Coding, SampleCoding
from .mcap_file import DiskFullError, NotMcapError
from .reader import ChannelData, Gap, LogError, RunContents, read_attachments, read_metadata, read_run
from .salvage import SalvageResult, salvage
from .schemas import PROFILE, PROFILE_VERSION
from .writer import RigLogWriter

__all__ = ["PROFILE", "PROFILE_VERSION", "ChannelData", "Coding", "DiskFullError", "Gap", "LogError",
           "NotMcapError", "RigLogWriter", "RunContents", "SalvageResult", "SampleCoding", "read_attachments",
           "read_metadata", "read_run", "salvage"]
