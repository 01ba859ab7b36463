"""Live joint read-out from the arm: the serial protocol, the counts-to-angles mapping, the reader.

- ``protocol``: the firmware's line protocol (``firmware/README.md``), pure.
- ``mapping``: the arm file's ``readout`` section and counts <-> θ, pure.
- ``reader``: ``JointReader``, a background thread on a serial port or pyserial URL; ``latest()``.
- ``simulator``: ``SimulatedArm``, a software board speaking the protocol on a pty or 127.0.0.1.
"""
