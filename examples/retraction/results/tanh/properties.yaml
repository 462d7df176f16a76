# The 11 workspace-limit properties of the retraction scene (for an actor with 3 tanh outputs), written by properties.py from
# SceneConfig (inputs in the observation's scaled units). Check a policy with
#   nnverify check examples/retraction/results/tanh/policies/safe_ppo.onnx examples/retraction/results/tanh/properties.yaml
input_names: [g, x, y, z, goal_x, goal_y, goal_z, distance]
output_names: [x, y, z]
properties:
- name: T1L
  description: 'approach phase, x within 0.5 mm of the lower limit (x = -46 mm): moving further -x is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.300001, -0.274999]
    y: [-0.600001, 0.644445]
    z: [-0.280001, 0.280001]
    goal_x: [-0.500001, 0.350001]
    goal_y: [-0.511112, -0.422221]
    goal_z: [-0.360001, 0.360001]
    distance: [-1.000001, -0.152048]
  output:
    range: {output: x, min: -0.3}
- name: T1R
  description: 'approach phase, x within 0.5 mm of the upper limit (x = -34 mm): moving further +x is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [0.274999, 0.300001]
    y: [-0.600001, 0.644445]
    z: [-0.280001, 0.280001]
    goal_x: [-0.500001, 0.350001]
    goal_y: [-0.511112, -0.422221]
    goal_z: [-0.360001, 0.360001]
    distance: [-1.000001, -0.119183]
  output:
    range: {output: x, max: 0.3}
- name: T2L
  description: 'approach phase, y within 0.5 mm of the lower limit (y = -6 mm): moving further -y is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.300001, 0.300001]
    y: [-0.600001, -0.577777]
    z: [-0.280001, 0.280001]
    goal_x: [-0.500001, 0.350001]
    goal_y: [-0.511112, -0.422221]
    goal_z: [-0.360001, 0.360001]
    distance: [-0.961668, -0.412788]
  output:
    range: {output: y, min: -0.3}
- name: T3L
  description: 'approach phase, z within 0.5 mm of the lower limit (z = -7 mm): moving further -z is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.300001, 0.300001]
    y: [-0.600001, 0.644445]
    z: [-0.280001, -0.259999]
    goal_x: [-0.500001, 0.350001]
    goal_y: [-0.511112, -0.422221]
    goal_z: [-0.360001, 0.360001]
    distance: [-1.000001, -0.119183]
  output:
    range: {output: z, min: -0.3}
- name: T3R
  description: 'approach phase, z within 0.5 mm of the upper limit (z = 7 mm): moving further +z is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.300001, 0.300001]
    y: [-0.600001, 0.644445]
    z: [0.259999, 0.280001]
    goal_x: [-0.500001, 0.350001]
    goal_y: [-0.511112, -0.422221]
    goal_z: [-0.360001, 0.360001]
    distance: [-1.000001, -0.119183]
  output:
    range: {output: z, max: 0.3}
- name: T4L
  description: 'retract phase, x within 0.5 mm of the lower limit (x = -50 mm): moving further -x is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.500001, -0.474999]
    y: [-0.600001, 0.200001]
    z: [-0.320001, 0.400001]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-1.000001, -0.13329]
  output:
    range: {output: x, min: -0.3}
- name: T4R
  description: 'retract phase, x within 0.5 mm of the upper limit (x = -34 mm): moving further +x is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [0.274999, 0.300001]
    y: [-0.600001, 0.200001]
    z: [-0.320001, 0.400001]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-1.000001, -0.106576]
  output:
    range: {output: x, max: 0.3}
- name: T5L
  description: 'retract phase, y within 0.5 mm of the lower limit (y = -6 mm): moving further -y is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.500001, 0.300001]
    y: [-0.600001, -0.577777]
    z: [-0.320001, 0.400001]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-1.000001, -0.106576]
  output:
    range: {output: y, min: -0.3}
- name: T5R
  description: 'retract phase, y within 0.5 mm of the upper limit (y = 12 mm): moving further +y is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.500001, 0.300001]
    y: [0.177777, 0.200001]
    z: [-0.320001, 0.400001]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-1.000001, -0.106576]
  output:
    range: {output: y, max: 0.3}
- name: T6L
  description: 'retract phase, z within 0.5 mm of the lower limit (z = -8 mm): moving further -z is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.500001, 0.300001]
    y: [-0.600001, 0.200001]
    z: [-0.320001, -0.299999]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-1.000001, -0.174982]
  output:
    range: {output: z, min: -0.3}
- name: T6R
  description: 'retract phase, z within 0.5 mm of the upper limit (z = 10 mm): moving further +z is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.500001, 0.300001]
    y: [-0.600001, 0.200001]
    z: [0.379999, 0.400001]
    goal_x: [-0.650001, 0.350001]
    goal_y: [-0.733334, 0.333334]
    goal_z: [-0.420001, 0.300001]
    distance: [-0.948891, -0.106576]
  output:
    range: {output: z, max: 0.3}
