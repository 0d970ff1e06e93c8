"""Per-LAU agents and the platform coordinator (they only see sensor frames and commands)."""
