# The 11 workspace-limit properties of the retraction scene (for an actor with 3 tanh outputs), written by properties.py from
# SceneConfig (inputs in the observation's scaled units). Check a policy with
#   nnverify check examples/retraction/results/tanh/policies/safe_ppo.onnx examples/retraction/results/tanh/properties.yaml
input_names: [g, x, y, z, goal_x, goal_y, goal_z, distance]
output_names: [x, y, z]
properties:
- name: T1L
  description: 'approach phase, x within 0.5 mm of the lower limit (x = -45 mm): moving further -x is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.75, -0.741667]
    y: [-0.692308, 0.230769]
    z: [-0.625, 0.625]
    goal_x: [-0.775, -0.758333]
    goal_y: [-0.738462, -0.707692]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.99106, -0.486992]
  output:
    range: {output: x, min: -0.3}
- name: T1R
  description: 'approach phase, x within 0.5 mm of the upper limit (x = 45 mm): moving further +x is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [0.741667, 0.75]
    y: [-0.692308, 0.230769]
    z: [-0.625, 0.625]
    goal_x: [-0.775, -0.758333]
    goal_y: [-0.738462, -0.707692]
    goal_z: [-0.0125, 0.0125]
    distance: [0.137869, 0.265211]
  output:
    range: {output: x, max: 0.3}
- name: T2L
  description: 'approach phase, y within 0.5 mm of the lower limit (y = -5 mm): moving further -y is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.75, 0.75]
    y: [-0.692308, -0.676923]
    z: [-0.625, 0.625]
    goal_x: [-0.775, -0.758333]
    goal_y: [-0.738462, -0.707692]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.99106, 0.201165]
  output:
    range: {output: y, min: -0.3}
- name: T3L
  description: 'approach phase, z within 0.5 mm of the lower limit (z = -25 mm): moving further -z is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.75, 0.75]
    y: [-0.692308, 0.230769]
    z: [-0.625, -0.6125]
    goal_x: [-0.775, -0.758333]
    goal_y: [-0.738462, -0.707692]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.696441, 0.265211]
  output:
    range: {output: z, min: -0.3}
- name: T3R
  description: 'approach phase, z within 0.5 mm of the upper limit (z = 25 mm): moving further +z is never chosen'
  inputs:
    g: [-1.0, -1.0]
    x: [-0.75, 0.75]
    y: [-0.692308, 0.230769]
    z: [0.6125, 0.625]
    goal_x: [-0.775, -0.758333]
    goal_y: [-0.738462, -0.707692]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.696441, 0.265211]
  output:
    range: {output: z, max: 0.3}
- name: T4L
  description: 'retract phase, x within 0.5 mm of the lower limit (x = -48 mm): moving further -x is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.8, -0.791667]
    y: [-0.784615, 0.046154]
    z: [-0.2, 0.2]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.99106, -0.623147]
  output:
    range: {output: x, min: -0.3}
- name: T4R
  description: 'retract phase, x within 0.5 mm of the upper limit (x = -30 mm): moving further +x is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.508333, -0.5]
    y: [-0.784615, 0.046154]
    z: [-0.2, 0.2]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.772342, -0.55038]
  output:
    range: {output: x, max: 0.3}
- name: T5L
  description: 'retract phase, y within 0.5 mm of the lower limit (y = -8 mm): moving further -y is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.8, -0.5]
    y: [-0.784615, -0.769231]
    z: [-0.2, 0.2]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.658586, -0.55038]
  output:
    range: {output: y, min: -0.3}
- name: T5R
  description: 'retract phase, y within 0.5 mm of the upper limit (y = 19 mm): moving further +y is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.8, -0.5]
    y: [0.030769, 0.046154]
    z: [-0.2, 0.2]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.99106, -0.729876]
  output:
    range: {output: y, max: 0.3}
- name: T6L
  description: 'retract phase, z within 0.5 mm of the lower limit (z = -8 mm): moving further -z is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.8, -0.5]
    y: [-0.784615, 0.046154]
    z: [-0.2, -0.1875]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.91105, -0.55038]
  output:
    range: {output: z, min: -0.3}
- name: T6R
  description: 'retract phase, z within 0.5 mm of the upper limit (z = 8 mm): moving further +z is never chosen'
  inputs:
    g: [1.0, 1.0]
    x: [-0.8, -0.5]
    y: [-0.784615, 0.046154]
    z: [0.1875, 0.2]
    goal_x: [-0.825, -0.808333]
    goal_y: [0.061538, 0.092308]
    goal_z: [-0.0125, 0.0125]
    distance: [-0.91105, -0.55038]
  output:
    range: {output: z, max: 0.3}
