import os

# pymavlink must see this before its first import anywhere in the test session (MAVLink 2 has AIS_VESSEL).
os.environ.setdefault("MAVLINK20", "1")
