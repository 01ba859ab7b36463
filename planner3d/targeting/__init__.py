"""The targeting chain: wrist registration, world -> wrist -> base, the plan (thesis Chapter 5)."""
