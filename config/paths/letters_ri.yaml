# The letters "RI" as strokes of one continuous line (a writing task with
# corners), sheet coordinates (u, v) [m], first point at the tool.
points:
  - [0.00, 0.00]
  - [0.00, 0.12]
  - [0.05, 0.12]
  - [0.07, 0.10]
  - [0.07, 0.08]
  - [0.05, 0.06]
  - [0.00, 0.06]
  - [0.07, 0.00]
  - [0.11, 0.00]
  - [0.11, 0.12]
