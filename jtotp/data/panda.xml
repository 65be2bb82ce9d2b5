<!--
  Franka Emika Panda (7 DOF) with the Franka Hand, fingers closed, for rigid-body dynamics only (no geometry).

  Sources (published facts, written out here by hand):
  - kinematics (joint frames) and joint ranges: Franka Emika, "Robot and interface specifications" (modified DH
    parameters), as in franka_ros/franka_description/robots/panda/panda.urdf.xacro;
  - link masses, centres of mass and inertia tensors: the identified parameters of C. Gaz, M. Cognetti, A. Oliva,
    P. Robuffo Giordano, A. De Luca, "Dynamic Identification of the Franka Emika Panda Robot With Retrieval of
    Feasible Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019, as published in franka_ros;
    hand and finger inertials as in franka_ros;
  - limits: Franka Emika data sheet ("Robot and interface specifications", joint space): velocity, acceleration,
    jerk, torque and torque rate per joint (custom numerics jtotp_* below; torque also as actuatorfrcrange).
  Frames: each link frame is its parent's, translated by pos and rotated by quat (w x y z); q(+-pi/2 about x) =
  (0.7071067811865476, +-0.7071067811865476, 0, 0).
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 -9.81" integrator="Euler"/>
  <custom>
    <numeric name="jtotp_velocity" data="2.175 2.175 2.175 2.175 2.61 2.61 2.61"/>
    <numeric name="jtotp_acceleration" data="15 7.5 10 12.5 15 20 20"/>
    <numeric name="jtotp_jerk" data="7500 3750 5000 6250 7500 10000 10000"/>
    <numeric name="jtotp_torque" data="87 87 87 87 12 12 12"/>
    <numeric name="jtotp_torque_rate" data="1000 1000 1000 1000 1000 1000 1000"/>
  </custom>
  <worldbody>
    <body name="link0">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973" actuatorfrcrange="-87 87"/>
        <body name="link2" quat="0.7071067811865476 -0.7071067811865476 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628" actuatorfrcrange="-87 87"/>
          <body name="link3" pos="0 -0.316 0" quat="0.7071067811865476 0.7071067811865476 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973" actuatorfrcrange="-87 87"/>
            <body name="link4" pos="0.0825 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698" actuatorfrcrange="-87 87"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" actuatorfrcrange="-12 12"/>
                <body name="link6" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" actuatorfrcrange="-12 12"/>
                  <body name="link7" pos="0.088 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" actuatorfrcrange="-12 12"/>
                    <!-- flange (link8) at z = 0.107, hand rotated by -pi/4 about z -->
                    <site name="flange" pos="0 0 0.107"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795325112867 0 0 -0.3826834323650898">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <body name="left_finger" pos="0 0 0.0584">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
