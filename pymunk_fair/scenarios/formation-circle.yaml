# Formation (paper §4.5): 3 agents form a circle of radius 0.5 around one landmark.
# Expected positions (one per agent) are the targets; the landmark(s) are the graph's goal nodes.
# Evaluate a circle-trained model on other shapes by loading this file with --agents 5.
name: formation-circle
description: "3 agents form a circle of radius 0.5 around one landmark (FA+FR)"
world: {size: 2.0, dt: 0.1, substeps: 4, damping: 0.25, max_speed: 2.0, force: 5.0}
agents: {count: 3, radius: 0.05, mass: 1.0, min_spacing: 0.105, obstacle_clearance: 0.2}
goals: {threshold: 0.05}
obstacles: {count: 0}
formation: {shape: circle, radius: 0.5, phase: agents, tolerance: 0.05}
# formation_target: assigned is the reference code's target (a central assignment; docs/observations.md).
observation: {sensing_radius: 1.0, ego_goals: 2, mode: dict, formation_target: assigned}
reward: {variant: FA+FR, fairness_lambda: 1.0, fairness_shift: 5.0, goal_reward: 30.0, collision_penalty: 30.0}
episode: {length: 25, finish_on: assigned}
