"""Live joint read-out from the arm: the serial protocol, the reader, a
simulated board. The counts-to-angles mapping is the arm's own (``planner3d.arm.readout_mapping``).

- ``protocol``: the firmware's line protocol (``firmware/README.md``), pure.
- ``reader``: ``JointReader``, a background thread on a serial port or pyserial URL; ``latest()``.
- ``simulator``: ``SimulatedArm``, a software board speaking the protocol on a pty or 127.0.0.1.
"""
