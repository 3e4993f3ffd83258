# nav3 with two kinds of agent (agents.groups): two fast, light ones and one slow, heavy one.
# Everything else is nav3's. The agents observe each other's (and their own) radius, mass,
# max_speed and max_force, so one shared policy can tell the kinds apart.
#
# Values relative to nav3's agent (radius 0.05, mass 1, max_speed 2, force 5 = 5 x mass):
# - fast-light: radius 0.04 (4/5), mass 0.5, max_speed 2.4 (+20%), max_force 3.0, i.e. an
#   acceleration of 6 instead of 5, whose terminal speed a dt / damping = 6 x 0.1 / 0.25 = 2.4
#   is exactly its max_speed, as nav3's 5 x 0.1 / 0.25 = 2 is nav3's max_speed (without the
#   extra force a higher max_speed would never be reached).
# - slow-heavy: radius 0.07 (7/5), mass 2, max_speed 1.5 (-25%), max_force 7.5: acceleration
#   3.75, terminal speed 1.5, its max_speed again.
# Both stay within the no-tunnelling rule at nav3's 4 substeps. agents.min_spacing is 0.15,
# above 2 x the largest radius (0.14); every agent is placed as if it had that radius.
name: nav3-hetero
description: "nav3 with 2 fast light agents and 1 slow heavy one (agents.groups)"
world: {size: 2.0, dt: 0.1, substeps: 4, damping: 0.25, max_speed: 2.0, force: 5.0}
agents:
  radius: 0.05
  mass: 1.0
  min_spacing: 0.15
  obstacle_clearance: 0.2
  groups:
    - {name: fast-light, count: 2, radius: 0.04, mass: 0.5, max_speed: 2.4, max_force: 3.0}
    - {name: slow-heavy, count: 1, radius: 0.07, mass: 2.0, max_speed: 1.5, max_force: 7.5}
goals: {count: 3, region_scale: 0.8, min_spacing: 0.12, obstacle_clearance: 0.2, threshold: 0.05}
obstacles: {count: 3, radius: 0.05, region_scale: 0.8}
observation: {sensing_radius: 1.0, ego_goals: 2, mode: dict}
reward:
  variant: FA+FR          # RA | OA | FA | FA+FR (paper §3.2.5)
  fairness_lambda: 1.0
  fairness_shift: 5.0
  fairness_epsilon: 1.0e-4
  goal_reward: 30.0
  collision_penalty: 30.0
  distance_scale: 1.0
collision: {agent_factor: 1.05, obstacle_factor: 2.0}
episode: {length: 25, finish_on: assigned}
