"""Control math of the paper (pure functions and small classes, no I/O): topology, disturbance
observer, sliding-mode laws, adaptive fuzzy switching, leader tracking, the robot's nominal
model.  Imports nothing else of the project."""
