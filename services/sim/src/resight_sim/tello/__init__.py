"""Tello SDK 2.0: command parsing and the UDP emulator."""
