"""The communication layer: key expressions, message types and codec, the bus (in-process and
Zenoh).  Imports nothing else of the project."""
