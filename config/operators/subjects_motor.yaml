# The five subjects of subjects.yaml with the human motor properties that make
# speed cost accuracy (robot_impedance/sim/operator.py): signal-dependent motor noise,
# std = k_sdn ‖F_arm‖ through a 5 Hz low-pass (Harris & Wolpert, Nature 394, 1998:
# noise std proportional to the motor command; k_sdn 0.4-0.55 is a calibration, not a
# measurement: larger than isometric force CVs (~0.05-0.2, Jones, Hamilton & Wolpert,
# J Neurophysiol 88, 2002) because the arm's impedance corrects part of it, chosen so
# that a 10 cm reach in 0.3 s scatters ~5-6 mm (SD) and one in 1.1 s ~1.2 mm, the
# order of Schmidt et al.'s impulse variability, Psychol Rev 86, 1979), and physiological
# tremor, 8-12 Hz (Elble & Koller, Tremor, 1990; McAuley & Marsden, Brain 123, 2000),
# sigma_tr 0.1-0.2 N per axis on the hand (about 0.05-0.15 m/s^2 RMS on hand + tool,
# tens of micrometres at 10 Hz). k_sdn calibrated so that each operator alone (a free
# 0.2 kg tool, no robot) shows Fitts' law: `python -m robot_impedance.experiments.comanip
# fitts` (docs/COMANIP.md). Everything else as subjects.yaml. SI units.
subjects:
  s1: {hand_mass: 1.0, arm_stiffness: 300.0, arm_damping: 30.0, grip_stiffness: 2000.0, grip_damping: 20.0, reaction_delay: 0.15, noise_std: 0.002, noise_hz: 2.0, plan_time: 8.0, comfort_force: 6.0, correction: 0.5,
       sdn_gain: 0.5, sdn_hz: 5.0, tremor_std: 0.15, tremor_hz: 10.0, seed: 1}
  s2: {hand_mass: 1.3, arm_stiffness: 450.0, arm_damping: 40.0, grip_stiffness: 2500.0, grip_damping: 25.0, reaction_delay: 0.12, noise_std: 0.0015, noise_hz: 2.5, plan_time: 6.5, comfort_force: 8.0, correction: 0.6,
       sdn_gain: 0.4, sdn_hz: 5.0, tremor_std: 0.12, tremor_hz: 11.0, seed: 2}
  s3: {hand_mass: 0.9, arm_stiffness: 220.0, arm_damping: 22.0, grip_stiffness: 1500.0, grip_damping: 15.0, reaction_delay: 0.2, noise_std: 0.003, noise_hz: 1.5, plan_time: 10.0, comfort_force: 5.0, correction: 0.4,
       sdn_gain: 0.55, sdn_hz: 5.0, tremor_std: 0.2, tremor_hz: 9.0, seed: 3}
  s4: {hand_mass: 1.5, arm_stiffness: 600.0, arm_damping: 50.0, grip_stiffness: 3000.0, grip_damping: 30.0, reaction_delay: 0.14, noise_std: 0.0025, noise_hz: 3.0, plan_time: 7.0, comfort_force: 7.0, correction: 0.5,
       sdn_gain: 0.45, sdn_hz: 5.0, tremor_std: 0.15, tremor_hz: 10.5, seed: 4}
  s5: {hand_mass: 1.1, arm_stiffness: 350.0, arm_damping: 35.0, grip_stiffness: 2000.0, grip_damping: 20.0, reaction_delay: 0.17, noise_std: 0.002, noise_hz: 2.0, plan_time: 9.0, comfort_force: 6.5, correction: 0.7,
       sdn_gain: 0.5, sdn_hz: 5.0, tremor_std: 0.1, tremor_hz: 9.5, seed: 5}
