"""The emulated radar: its CAN node, its ADC stream over UDP, their sources, and its process."""
