# Pick up a box from the floor and carry it (HOI). See docs/sampling.md.
# World frame: metres, y up, 30 fps. The grid (4.8 x 2.4 x 4.8 m at paper size)
# is centred on `start`, the subject's first-frame pelvis.
text: a person walks to the box, picks it up and carries it forward
start: [0.0, 0.93, 0.0]      # first-frame pelvis (x, y, z); y ~ 0.93 for feet on the floor
facing: 0                    # yaw in degrees at frame 0: 0 faces +z, 90 faces +x
fps: 30
objects:
  - name: box
    mesh: {box: [0.4, 0.3, 0.4]}   # full extents (m); or a mesh file relative to this file
    points: 1000
    poses:                          # one static pose, broadcast to every frame
      rotation: [0, 0, 0]           # axis-angle (radians); or a 3x3 matrix / quaternion (w, x, y, z)
      translation: [0.0, 0.15, 0.9] # resting on the floor, 0.9 m in front
