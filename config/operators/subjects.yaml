# Five simulated operators for the co-manipulation studies (seed 1, §3; model in
# robot_impedance/sim/operator.py). Values are plausible for a human arm guiding a handle
# (arm stiffness of a relaxed to moderately co-contracted arm 200-600 N/m, hand
# mass about 1-1.5 kg, visuomotor reaction 0.12-0.2 s), spread so that the five
# differ in pace, firmness and steadiness. SI units.
subjects:
  s1: {hand_mass: 1.0, arm_stiffness: 300.0, arm_damping: 30.0, grip_stiffness: 2000.0, grip_damping: 20.0,
       reaction_delay: 0.15, noise_std: 0.0020, noise_hz: 2.0, plan_time: 8.0, comfort_force: 6.0,
       correction: 0.5, seed: 1}
  s2: {hand_mass: 1.3, arm_stiffness: 450.0, arm_damping: 40.0, grip_stiffness: 2500.0, grip_damping: 25.0,
       reaction_delay: 0.12, noise_std: 0.0015, noise_hz: 2.5, plan_time: 6.5, comfort_force: 8.0,
       correction: 0.6, seed: 2}
  s3: {hand_mass: 0.9, arm_stiffness: 220.0, arm_damping: 22.0, grip_stiffness: 1500.0, grip_damping: 15.0,
       reaction_delay: 0.20, noise_std: 0.0030, noise_hz: 1.5, plan_time: 10.0, comfort_force: 5.0,
       correction: 0.4, seed: 3}
  s4: {hand_mass: 1.5, arm_stiffness: 600.0, arm_damping: 50.0, grip_stiffness: 3000.0, grip_damping: 30.0,
       reaction_delay: 0.14, noise_std: 0.0025, noise_hz: 3.0, plan_time: 7.0, comfort_force: 7.0,
       correction: 0.5, seed: 4}
  s5: {hand_mass: 1.1, arm_stiffness: 350.0, arm_damping: 35.0, grip_stiffness: 2000.0, grip_damping: 20.0,
       reaction_delay: 0.17, noise_std: 0.0020, noise_hz: 2.0, plan_time: 9.0, comfort_force: 6.5,
       correction: 0.7, seed: 5}
