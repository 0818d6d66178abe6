# LASA handwriting, protocol 1.1 (shared/spec/lasa-protocol.md)
name: lasa
shape: Angle
train: [1, 2, 3, 4]
test: [5, 6, 7]
goal_radius: 1.0
horizon_factor: 30.0
grid_per_axis: 4
divergence_factor: 1000.0
