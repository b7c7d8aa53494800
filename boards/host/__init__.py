"""Host-side tools for talking to the board (pure Python)."""
