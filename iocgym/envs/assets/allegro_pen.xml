<mujoco model="allegro_pen">
  <!-- Written by iocgym.envs.allegro_model from shared/robots.md; do not edit by hand. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual><quality shadowsize="0"/><global offwidth="640" offheight="480"/></visual>
  <default>
    <joint damping="0.05" armature="0.0005"/>
    <default class="visual"><geom contype="0" conaffinity="0" density="0" rgba="0.2 0.2 0.2 1"/></default>
  </default>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1" castshadow="false"/>
    <camera name="paper_cam" pos="0.22 -0.30 0.24" mode="targetbody" target="pen"/>
    <geom name="paper" type="box" pos="0 0 -0.002" size="0.12 0.12 0.002" rgba="1 1 1 1"
          contype="2" conaffinity="2" friction="0.2 0.005 0.0001" solref="0.004 1"/>
    <body name="palm" pos="-0.0858475104 0.0433331688 0.0875600418" quat="0.303588345 -0.945171286 0.120355131 -0">
      <inertial pos="-0.0093 0 -0.0475" mass="0.4154" diaginertia="0.0005 0.0004 0.0002"/>
      <geom type="box" pos="-0.0093 0 -0.0475" size="0.0204 0.0565 0.0475" class="visual" rgba="0.15 0.15 0.15 1"/>
<body name="ff_base" pos="0 0.0435 -0.001542" quat="0.999048 -0.0436194 0 0">
<inertial pos="0 0 0.0082" mass="0.0119" diaginertia="2.66718667e-07 2.66718667e-07 3.808e-07"/>
<joint name="ff_j0" axis="0 0 1" range="-0.47 0.47"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0164" size="0.0098" class="visual"/>
<body name="ff_link1" pos="0 0 0.0164">
<inertial pos="0 0 0.027" mass="0.065" diaginertia="1.5795e-05 1.5795e-05 2.08e-06"/>
<joint name="ff_j1" axis="0 1 0" range="-0.196 1.61"/>
<geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.0098" class="visual"/>
<body name="ff_link2" pos="0 0 0.054">
<inertial pos="0 0 0.0192" mass="0.0355" diaginertia="4.36224e-06 4.36224e-06 1.136e-06"/>
<joint name="ff_j2" axis="0 1 0" range="-0.174 1.709"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0384" size="0.0098" class="visual"/>
<body name="ff_link3" pos="0 0 0.0384">
<inertial pos="0 0 0.01335" mass="0.0096" diaginertia="5.70312e-07 5.70312e-07 3.072e-07"/>
<joint name="ff_j3" axis="0 1 0" range="-0.227 1.618"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0267" size="0.0098" class="visual"/>
<body name="ff_tip" pos="0 0 0.0267">
<inertial pos="0 0 0" mass="0.0168" diaginertia="2e-06 2e-06 2e-06"/>
<geom type="sphere" size="0.012" class="visual" rgba="0.9 0.9 0.9 1"/>
<site name="ff_tip" size="0.002"/>
</body>
</body>
</body>
</body>
</body>
<body name="mf_base" pos="0 0 0.0007" quat="1 0 0 0">
<inertial pos="0 0 0.0082" mass="0.0119" diaginertia="2.66718667e-07 2.66718667e-07 3.808e-07"/>
<joint name="mf_j0" axis="0 0 1" range="-0.47 0.47"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0164" size="0.0098" class="visual"/>
<body name="mf_link1" pos="0 0 0.0164">
<inertial pos="0 0 0.027" mass="0.065" diaginertia="1.5795e-05 1.5795e-05 2.08e-06"/>
<joint name="mf_j1" axis="0 1 0" range="-0.196 1.61"/>
<geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.0098" class="visual"/>
<body name="mf_link2" pos="0 0 0.054">
<inertial pos="0 0 0.0192" mass="0.0355" diaginertia="4.36224e-06 4.36224e-06 1.136e-06"/>
<joint name="mf_j2" axis="0 1 0" range="-0.174 1.709"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0384" size="0.0098" class="visual"/>
<body name="mf_link3" pos="0 0 0.0384">
<inertial pos="0 0 0.01335" mass="0.0096" diaginertia="5.70312e-07 5.70312e-07 3.072e-07"/>
<joint name="mf_j3" axis="0 1 0" range="-0.227 1.618"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0267" size="0.0098" class="visual"/>
<body name="mf_tip" pos="0 0 0.0267">
<inertial pos="0 0 0" mass="0.0168" diaginertia="2e-06 2e-06 2e-06"/>
<geom type="sphere" size="0.012" class="visual" rgba="0.9 0.9 0.9 1"/>
<site name="mf_tip" size="0.002"/>
</body>
</body>
</body>
</body>
</body>
<body name="rf_base" pos="0 -0.0435 -0.001542" quat="0.999048 0.0436194 0 0">
<inertial pos="0 0 0.0082" mass="0.0119" diaginertia="2.66718667e-07 2.66718667e-07 3.808e-07"/>
<joint name="rf_j0" axis="0 0 1" range="-0.47 0.47"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0164" size="0.0098" class="visual"/>
<body name="rf_link1" pos="0 0 0.0164">
<inertial pos="0 0 0.027" mass="0.065" diaginertia="1.5795e-05 1.5795e-05 2.08e-06"/>
<joint name="rf_j1" axis="0 1 0" range="-0.196 1.61"/>
<geom type="capsule" fromto="0 0 0 0 0 0.054" size="0.0098" class="visual"/>
<body name="rf_link2" pos="0 0 0.054">
<inertial pos="0 0 0.0192" mass="0.0355" diaginertia="4.36224e-06 4.36224e-06 1.136e-06"/>
<joint name="rf_j2" axis="0 1 0" range="-0.174 1.709"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0384" size="0.0098" class="visual"/>
<body name="rf_link3" pos="0 0 0.0384">
<inertial pos="0 0 0.01335" mass="0.0096" diaginertia="5.70312e-07 5.70312e-07 3.072e-07"/>
<joint name="rf_j3" axis="0 1 0" range="-0.227 1.618"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0267" size="0.0098" class="visual"/>
<body name="rf_tip" pos="0 0 0.0267">
<inertial pos="0 0 0" mass="0.0168" diaginertia="2e-06 2e-06 2e-06"/>
<geom type="sphere" size="0.012" class="visual" rgba="0.9 0.9 0.9 1"/>
<site name="rf_tip" size="0.002"/>
</body>
</body>
</body>
</body>
</body>
<body name="th_base" pos="-0.0182 0.019333 -0.045987" quat="0.477714 -0.521334 -0.521334 -0.477714">
<inertial pos="-0.0135 0.0025 0.01995" mass="0.0176" diaginertia="3.44081467e-06 3.44081467e-06 5.632e-07"/>
<joint name="th_j0" axis="-1 0 0" range="0.263 1.396"/>
<geom type="capsule" fromto="0 0 0 -0.027 0.005 0.0399" size="0.0098" class="visual"/>
<body name="th_link1" pos="-0.027 0.005 0.0399">
<inertial pos="0 0 0.00885" mass="0.0119" diaginertia="3.1067925e-07 3.1067925e-07 3.808e-07"/>
<joint name="th_j1" axis="0 0 1" range="-0.105 1.163"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0177" size="0.0098" class="visual"/>
<body name="th_link2" pos="0 0 0.0177">
<inertial pos="0 0 0.0257" mass="0.038" diaginertia="8.36620667e-06 8.36620667e-06 1.216e-06"/>
<joint name="th_j2" axis="0 1 0" range="-0.189 1.644"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0514" size="0.0098" class="visual"/>
<body name="th_link3" pos="0 0 0.0514">
<inertial pos="0 0 0.02115" mass="0.0388" diaginertia="5.785371e-06 5.785371e-06 1.2416e-06"/>
<joint name="th_j3" axis="0 1 0" range="-0.162 1.719"/>
<geom type="capsule" fromto="0 0 0 0 0 0.0423" size="0.0098" class="visual"/>
<body name="th_tip" pos="0 0 0.0423">
<inertial pos="0 0 0" mass="0.0168" diaginertia="2e-06 2e-06 2e-06"/>
<geom type="sphere" size="0.012" class="visual" rgba="0.9 0.9 0.9 1"/>
<site name="th_tip" size="0.002"/>
</body>
</body>
</body>
</body>
</body>
    </body>
    <body name="pen" pos="0 0 0.0855" quat="1.12998246e-17 0.188612729 -0.982051546 5.15568844e-17">
      <freejoint name="pen_free"/>
      <inertial pos="0 0 0" mass="0.02" diaginertia="3.26666667e-05 3.26666667e-05 1e-05"/>
      <geom type="capsule" fromto="0 0 -0.060000 0 0 0.068000" size="0.0075" class="visual" rgba="0.1 0.3 0.8 1"/>
      <geom type="cylinder" fromto="0 0 0.068000 0 0 0.080000" size="0.002" class="visual" rgba="0.1 0.1 0.1 1"/>
      <geom name="pen_tip_geom" type="sphere" pos="0 0 0.08" size="0.0015" contype="2" conaffinity="2"
            friction="0.2 0.005 0.0001" solref="0.004 1" rgba="0 0 0 1"/>
      <site name="pen_tip" pos="0 0 0.08" size="0.001"/>
    </body>
  </worldbody>
  <actuator>
<position name="ff_a0" joint="ff_j0" kp="30.0" ctrlrange="-0.47 0.47" forcerange="-0.7 0.7"/>
<position name="ff_a1" joint="ff_j1" kp="30.0" ctrlrange="-0.196 1.61" forcerange="-0.7 0.7"/>
<position name="ff_a2" joint="ff_j2" kp="30.0" ctrlrange="-0.174 1.709" forcerange="-0.7 0.7"/>
<position name="ff_a3" joint="ff_j3" kp="30.0" ctrlrange="-0.227 1.618" forcerange="-0.7 0.7"/>
<position name="mf_a0" joint="mf_j0" kp="30.0" ctrlrange="-0.47 0.47" forcerange="-0.7 0.7"/>
<position name="mf_a1" joint="mf_j1" kp="30.0" ctrlrange="-0.196 1.61" forcerange="-0.7 0.7"/>
<position name="mf_a2" joint="mf_j2" kp="30.0" ctrlrange="-0.174 1.709" forcerange="-0.7 0.7"/>
<position name="mf_a3" joint="mf_j3" kp="30.0" ctrlrange="-0.227 1.618" forcerange="-0.7 0.7"/>
<position name="rf_a0" joint="rf_j0" kp="30.0" ctrlrange="-0.47 0.47" forcerange="-0.7 0.7"/>
<position name="rf_a1" joint="rf_j1" kp="30.0" ctrlrange="-0.196 1.61" forcerange="-0.7 0.7"/>
<position name="rf_a2" joint="rf_j2" kp="30.0" ctrlrange="-0.174 1.709" forcerange="-0.7 0.7"/>
<position name="rf_a3" joint="rf_j3" kp="30.0" ctrlrange="-0.227 1.618" forcerange="-0.7 0.7"/>
<position name="th_a0" joint="th_j0" kp="30.0" ctrlrange="0.263 1.396" forcerange="-0.7 0.7"/>
<position name="th_a1" joint="th_j1" kp="30.0" ctrlrange="-0.105 1.163" forcerange="-0.7 0.7"/>
<position name="th_a2" joint="th_j2" kp="30.0" ctrlrange="-0.189 1.644" forcerange="-0.7 0.7"/>
<position name="th_a3" joint="th_j3" kp="30.0" ctrlrange="-0.162 1.719" forcerange="-0.7 0.7"/>
  </actuator>
</mujoco>
