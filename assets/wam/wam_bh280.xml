<!--
  Barrett WAM 7-DOF arm with BH280 hand, authored for torchdmp from Barrett's published
  figures (sources: assets/README.md). Primitive geometry only (no meshes).

  Frames: the world frame of this file is the robot base frame: origin at the centre of the
  base mounting plate, z up. Every arm body sits exactly at a standard (Spong) DH frame:
  body link{i+1} is placed in body link{i} at pos (a_i, 0, d_i) rotated by Rx(alpha_i), and
  link{i}'s hinge turns about its local z, so the compiled chain equals
  Tz(0.346) * prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i). The site "wam_flange" is DH frame 7.

  Collision bits: robot geoms contype 2 / conaffinity 5 (they touch the scene, bit 1, and the
  object, bit 4, but never each other).
-->
<mujoco model="wam_bh280">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="wam">
      <joint damping="0.1" armature="0.01"/>
      <geom contype="2" conaffinity="5" rgba="0.78 0.78 0.80 1" condim="3" friction="0.6 0.005 0.0001"/>
      <site group="4" rgba="1 0 0 1" size="0.005"/>
    </default>
    <default class="bh">
      <joint damping="0.01" armature="0.001"/>
      <geom contype="2" conaffinity="5" rgba="0.25 0.25 0.28 1" condim="4" priority="1"
            friction="1.5 0.02 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
      <default class="bh_finger_act">
        <position kp="2.0" kv="0.06" forcerange="-1.5 1.5"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="wam_base" pos="0 0 0" childclass="wam">
      <geom name="wam_base_plate" type="box" size="0.12 0.12 0.01" pos="0 0 0.01" mass="4"/>
      <geom name="wam_base_column" type="cylinder" size="0.09 0.1" pos="0 0 0.12" mass="6"/>
      <!-- DH joint 1 at the shoulder, 0.346 m above the plate -->
      <body name="wam_link1" pos="0 0 0.346">
        <joint name="wam_j1" axis="0 0 1" range="-2.6 2.6"/>
        <geom name="wam_link1_geom" type="capsule" fromto="0 0 -0.11 0 0 -0.01" size="0.085" mass="10.7677"/>
        <body name="wam_link2" pos="0 0 0" axisangle="1 0 0 -1.5707963267948966">
          <joint name="wam_j2" axis="0 0 1" range="-2.0 2.0"/>
          <geom name="wam_link2_geom" type="cylinder" fromto="0 0 -0.09 0 0 0.09" size="0.07" mass="3.8749"/>
          <body name="wam_link3" pos="0 0 0" axisangle="1 0 0 1.5707963267948966">
            <joint name="wam_j3" axis="0 0 1" range="-2.8 2.8"/>
            <geom name="wam_link3_geom" type="capsule" fromto="0 0 0.1 0 0 0.47" size="0.045" mass="1.8023"/>
            <body name="wam_link4" pos="0.045 0 0.55" axisangle="1 0 0 -1.5707963267948966">
              <joint name="wam_j4" axis="0 0 1" range="-0.9 3.1"/>
              <geom name="wam_elbow_geom" type="cylinder" fromto="0 0 -0.05 0 0 0.05" size="0.05" mass="0.8"/>
              <geom name="wam_forearm_geom" type="capsule" fromto="-0.045 -0.06 0 -0.045 -0.22 0" size="0.04" mass="1.3727"/>
              <body name="wam_link5" pos="-0.045 0 0" axisangle="1 0 0 1.5707963267948966">
                <joint name="wam_j5" axis="0 0 1" range="-4.76 1.24"/>
                <geom name="wam_link5_geom" type="cylinder" fromto="0 0 0.22 0 0 0.255" size="0.045" mass="0.3566"/>
                <body name="wam_link6" pos="0 0 0.3" axisangle="1 0 0 -1.5707963267948966">
                  <joint name="wam_j6" axis="0 0 1" range="-1.6 1.6"/>
                  <geom name="wam_link6_geom" type="sphere" size="0.045" mass="0.4092"/>
                  <body name="wam_link7" pos="0 0 0" axisangle="1 0 0 1.5707963267948966">
                    <joint name="wam_j7" axis="0 0 1" range="-3.0 3.0"/>
                    <geom name="wam_link7_geom" type="cylinder" fromto="0 0 0.03 0 0 0.06" size="0.04" mass="0.0755"/>
                    <site name="wam_flange" pos="0 0 0.06"/>

                    <!-- BH280 hand. Palm frame = flange frame: z is the palm normal, the palm face
                         lies Dw = 0.076 m out. F1/F2 spread axes at x = -/+Aw, their flexion axes
                         A1 further along -y; F3's flexion axis at y = +A1. -->
                    <body name="bh_palm" pos="0 0 0.06" childclass="bh">
                      <geom name="bh_palm_geom" type="cylinder" fromto="0 0 0.0 0 0 0.076" size="0.055" mass="0.66"/>
                      <site name="grasp_site" pos="0 0 0.151" group="4" rgba="0 1 0 1" size="0.006"/>
                      <site name="bh_palm_centre" pos="0 0 0.076" group="4" size="0.004"/>

                      <body name="bh_f1_knuckle" pos="-0.025 0 0.076">
                        <joint name="bh_f1_spread" axis="0 0 -1" range="0 3.141592653589793"/>
                        <geom name="bh_f1_knuckle_geom" type="box" size="0.012 0.03 0.008" pos="0 -0.025 0.008" mass="0.02"/>
                        <body name="bh_f1_prox" pos="0 -0.05 0.012">
                          <joint name="bh_f1_prox" axis="-1 0 0" range="0 2.443460952792061"/>
                          <geom name="bh_f1_prox_geom" type="capsule" fromto="0 -0.008 0 0 -0.07 0" size="0.011" mass="0.08"/>
                          <body name="bh_f1_dist" pos="0 -0.07 0" axisangle="-1 0 0 0.7330382858376184">
                            <joint name="bh_f1_dist" axis="-1 0 0" range="0 0.8377580409572781"/>
                            <geom name="bh_f1_dist_geom" type="capsule" fromto="0 -0.006 0 0 -0.05 0" size="0.0095" mass="0.05"/>
                          </body>
                        </body>
                      </body>

                      <body name="bh_f2_knuckle" pos="0.025 0 0.076">
                        <joint name="bh_f2_spread" axis="0 0 1" range="0 3.141592653589793"/>
                        <geom name="bh_f2_knuckle_geom" type="box" size="0.012 0.03 0.008" pos="0 -0.025 0.008" mass="0.02"/>
                        <body name="bh_f2_prox" pos="0 -0.05 0.012">
                          <joint name="bh_f2_prox" axis="-1 0 0" range="0 2.443460952792061"/>
                          <geom name="bh_f2_prox_geom" type="capsule" fromto="0 -0.008 0 0 -0.07 0" size="0.011" mass="0.08"/>
                          <body name="bh_f2_dist" pos="0 -0.07 0" axisangle="-1 0 0 0.7330382858376184">
                            <joint name="bh_f2_dist" axis="-1 0 0" range="0 0.8377580409572781"/>
                            <geom name="bh_f2_dist_geom" type="capsule" fromto="0 -0.006 0 0 -0.05 0" size="0.0095" mass="0.05"/>
                          </body>
                        </body>
                      </body>

                      <body name="bh_f3_prox" pos="0 0.05 0.088">
                        <joint name="bh_f3_prox" axis="1 0 0" range="0 2.443460952792061"/>
                        <geom name="bh_f3_prox_geom" type="capsule" fromto="0 0.008 0 0 0.07 0" size="0.011" mass="0.08"/>
                        <body name="bh_f3_dist" pos="0 0.07 0" axisangle="1 0 0 0.7330382858376184">
                          <joint name="bh_f3_dist" axis="1 0 0" range="0 0.8377580409572781"/>
                          <geom name="bh_f3_dist_geom" type="capsule" fromto="0 0.006 0 0 0.05 0" size="0.0095" mass="0.05"/>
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
    </body>
  </worldbody>

  <equality>
    <!-- BH280 coupling: distal = proximal / 3 (gear ratios 125:1 and 375:1); F2 spread = F1 spread -->
    <joint name="bh_f1_coupling" joint1="bh_f1_dist" joint2="bh_f1_prox" polycoef="0 0.3333333333333333 0 0 0" solref="0.005 1"/>
    <joint name="bh_f2_coupling" joint1="bh_f2_dist" joint2="bh_f2_prox" polycoef="0 0.3333333333333333 0 0 0" solref="0.005 1"/>
    <joint name="bh_f3_coupling" joint1="bh_f3_dist" joint2="bh_f3_prox" polycoef="0 0.3333333333333333 0 0 0" solref="0.005 1"/>
    <joint name="bh_spread_coupling" joint1="bh_f2_spread" joint2="bh_f1_spread" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- Arm: computed-torque control = feed-forward torque (motor) + PD on the reference
         (position actuator kp, velocity actuator kv), Barrett's shipped joint gains. -->
    <motor name="wam_ff_j1" joint="wam_j1"/>
    <motor name="wam_ff_j2" joint="wam_j2"/>
    <motor name="wam_ff_j3" joint="wam_j3"/>
    <motor name="wam_ff_j4" joint="wam_j4"/>
    <motor name="wam_ff_j5" joint="wam_j5"/>
    <motor name="wam_ff_j6" joint="wam_j6"/>
    <motor name="wam_ff_j7" joint="wam_j7"/>
    <position name="wam_kp_j1" joint="wam_j1" kp="900"/>
    <position name="wam_kp_j2" joint="wam_j2" kp="2500"/>
    <position name="wam_kp_j3" joint="wam_j3" kp="600"/>
    <position name="wam_kp_j4" joint="wam_j4" kp="500"/>
    <position name="wam_kp_j5" joint="wam_j5" kp="50"/>
    <position name="wam_kp_j6" joint="wam_j6" kp="50"/>
    <position name="wam_kp_j7" joint="wam_j7" kp="8"/>
    <velocity name="wam_kv_j1" joint="wam_j1" kv="10"/>
    <velocity name="wam_kv_j2" joint="wam_j2" kv="20"/>
    <velocity name="wam_kv_j3" joint="wam_j3" kv="5"/>
    <velocity name="wam_kv_j4" joint="wam_j4" kv="2"/>
    <velocity name="wam_kv_j5" joint="wam_j5" kv="0.5"/>
    <velocity name="wam_kv_j6" joint="wam_j6" kv="0.5"/>
    <velocity name="wam_kv_j7" joint="wam_j7" kv="0.05"/>
    <!-- Hand: position servos on F1 spread (F2 follows) and the three proximal flexions
         (distal links follow through the coupling). -->
    <position name="bh_spread" joint="bh_f1_spread" class="bh_finger_act" ctrlrange="0 3.141592653589793"/>
    <position name="bh_f1" joint="bh_f1_prox" class="bh_finger_act" ctrlrange="0 2.443460952792061"/>
    <position name="bh_f2" joint="bh_f2_prox" class="bh_finger_act" ctrlrange="0 2.443460952792061"/>
    <position name="bh_f3" joint="bh_f3_prox" class="bh_finger_act" ctrlrange="0 2.443460952792061"/>
  </actuator>
</mujoco>
