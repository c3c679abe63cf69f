"""The ground station: the simulator's team tick flying PX4 vehicles over MAVLink.

``mavlink`` (the wire: PX4's modes, commands with acks, setpoints and state messages, every
frame conversion at this boundary), ``vehicles`` (VEHICLES.toml), ``vehicle_sim`` (a
simulated PX4 vehicle on UDP), ``station`` (the real-time loop, the offboard protocol and
the failsafes). Needs the optional extra ``safehull[mavlink]`` (pymavlink).
"""
