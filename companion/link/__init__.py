"""The pymavlink adapter: connection URLs, decoding into the core's types, encoding of commands.

Importing this package selects MAVLink 2 for pymavlink (``MAVLINK20=1``) before anything imports
``mavutil``: with MAVLink 1 there is no AIS_VESSEL. The core never imports this package.
"""

import os

os.environ["MAVLINK20"] = "1"
