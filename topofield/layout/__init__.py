"""Region layouts proposed from the scan itself: rooms from geometry, names from what the room holds."""
