format: ccmma-arm
format_version: 1
name: compact-4dof
description: >-
  A second arm of the paper's layout with other dimensions, for tests and demonstrations: a
  vertical screw and three revolute joints about nominally vertical axes, shorter links, other
  joint offsets, a small zero offset on joint 3 and a probe offset from the last frame.
assumptions:
  - "Dimensions are illustrative, not those of a real instrument."
joints:
  - {type: prismatic, name: z1, l: 80.0,  d: 10.0,  alpha: 0.0, beta: 0.0, theta: 0.0, range: [-400.0, 400.0]}
  - {type: revolute,  name: q2, l: 450.0, d: 25.0,  alpha: 0.0, beta: 0.0, theta: 0.0, range_deg: [-160, 160]}
  - {type: revolute,  name: q3, l: 380.0, d: -30.0, alpha: 0.0, beta: 0.0, theta: 0.1, range_deg: [-150, 150]}
  - {type: revolute,  name: q4, l: 120.0, d: 20.0,  alpha: 0.0, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
tool_mm: [15.0, 5.0, -35.0]
