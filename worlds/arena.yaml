# A TurtleBot3-world-like arena: a hexagonal wall (circumradius 2.8 m, flat sides facing ±x)
# around a 3 × 3 grid of round pillars (radius 0.15 m, 1.1 m apart), as in ROBOTIS's
# turtlebot3_gazebo `turtlebot3_world`. The robot starts where that world's launch file puts it
# (x -2.0, y -0.5). Units: m, rad; frame `map` (REP-103).
name: arena
start: [-2.0, -0.5, 0.0]
walls:
  - [[2.4249, 1.4], [0.0, 2.8], [-2.4249, 1.4], [-2.4249, -1.4], [-0.0, -2.8], [2.4249, -1.4], [2.4249, 1.4]]
pillars:
  - [-1.1, -1.1, 0.15]
  - [-1.1, 0.0, 0.15]
  - [-1.1, 1.1, 0.15]
  - [0.0, -1.1, 0.15]
  - [0.0, 0.0, 0.15]
  - [0.0, 1.1, 0.15]
  - [1.1, -1.1, 0.15]
  - [1.1, 0.0, 0.15]
  - [1.1, 1.1, 0.15]
