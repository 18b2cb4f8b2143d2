import os
from pathlib import Path

# pymavlink must see this before its first import anywhere in the test session (MAVLink 2 has AIS_VESSEL).
os.environ.setdefault("MAVLINK20", "1")
# The real ArduRover captures (copied from shared/fixtures/ardurover, with their README); tests read
# this one path so that a clean clone tests against them without anything beside it.
os.environ.setdefault("ARDUROVER_FIXTURES", str(Path(__file__).resolve().parent / "fixtures" / "ardurover"))
