# Properties of examples/tiny/policy.onnx (see make_policy.py). Format: docs/properties.md
input_names: [x, target, gripper]
output_names: [left, stay, right]
properties:
  - name: right_wall_never_right
    description: at the right wall the policy never pushes further right
    inputs: {x: [0.95, 1.0], target: [-1, 1], gripper: [1, 1]}
    output: {not_argmax: right}

  - name: left_of_target_never_left
    description: well left of the target it never moves left
    inputs: {x: [-1, -0.5], target: [0, 1], gripper: [1, 1]}
    output: {not_argmax: left}

  - name: far_left_goes_right
    description: far left of the target, moving right beats staying
    inputs: {x: [-1, -0.6], target: [0.6, 1], gripper: [1, 1]}
    output: {greater: {output: right, than: stay}}
