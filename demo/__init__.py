"""The product end to end: simulate, train, export, stream (above the four rooms)."""
