# A small house, 8 × 6 m: a 1 m corridor across the middle (y 2.6–3.6) with four rooms off it
# through 0.9 m doors, a table and a round pillar. The robot starts at the west end of the
# corridor. Units: m, rad; frame `map` (REP-103).
name: house
start: [0.7, 3.1, 0.0]
walls:
  # outer wall
  - [[0, 0], [8, 0], [8, 6], [0, 6], [0, 0]]
  # corridor, south side: doors at x 1.5–2.4 and 5.5–6.4
  - [[0, 2.6], [1.5, 2.6]]
  - [[2.4, 2.6], [5.5, 2.6]]
  - [[6.4, 2.6], [8, 2.6]]
  # corridor, north side: doors at x 1.0–1.9 and 5.0–5.9
  - [[0, 3.6], [1.0, 3.6]]
  - [[1.9, 3.6], [5.0, 3.6]]
  - [[5.9, 3.6], [8, 3.6]]
  # between the south rooms, and between the north rooms
  - [[4, 0], [4, 2.6]]
  - [[3, 3.6], [3, 6]]
  # a table in the north-east room
  - [[6.2, 4.6], [7.0, 4.6], [7.0, 5.2], [6.2, 5.2], [6.2, 4.6]]
pillars:
  # a round pillar in the south-west room
  - [2.0, 1.0, 0.2]
