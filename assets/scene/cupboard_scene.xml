<!--
  Pick-and-place scene of Stulp & Schaal (2011), section V: the Barrett WAM + BH280 in front
  of a cupboard with four shelves; a cylinder (30 cm tall, 4 cm radius) on the centre shelf.

  World frame = robot base frame (origin at the centre of the WAM base plate, z up). The
  cupboard stands in front of the robot along +y; the hand "points at the shelves" along +y.
  Shelf tops (z, m): -0.40 (bottom, outside the fixed-orientation workspace), -0.05 (lower),
  0.30 (centre), 0.65 (upper); top panel underside 1.00. Front edge y = 0.76, back y = 1.11.
  Floor at z = -0.42; the base plate sits on a pedestal.
  Sources of every figure: assets/README.md.

  Collision bits: scene contype 1 / conaffinity 6, robot 2 / 5, object 4 / 3.
  Friction: cupboard and cylinder 0.2, below r/h = 0.27 for a push at the grasp height, so
  a palm pushing the cylinder slides it instead of tipping it; the hand's geoms have
  contact priority 1 and set the finger-cylinder friction (1.5).
-->
<mujoco model="wam_bh280_cupboard">
  <include file="../wam/wam_bh280.xml"/>

  <compiler angle="radian" autolimits="true"/>
  <!-- 1200 Hz physics (4 substeps per 300 Hz control tick), implicit-in-velocity integration. -->
  <option timestep="0.0008333333333333334" integrator="implicitfast" cone="elliptic"
          impratio="10" noslip_iterations="2" gravity="0 0 -9.81">
    <flag multiccd="enable"/>
  </option>
  <size memory="8M"/>

  <visual>
    <global offwidth="1280" offheight="960" azimuth="-130" elevation="-20"/>
    <quality shadowsize="2048"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
  </visual>

  <default>
    <default class="cupboard">
      <geom type="box" contype="1" conaffinity="6" condim="3" friction="0.2 0.005 0.0001"
            rgba="0.72 0.56 0.38 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.30 0.32 0.35" rgb2="0.24 0.26 0.29"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="6 6" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light name="key" pos="1.5 -1.0 2.5" dir="-0.5 0.4 -1" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.42" material="floor"
          contype="1" conaffinity="6"/>
    <!-- pedestal the WAM base plate sits on (top face at z = 0) -->
    <geom name="pedestal" class="cupboard" type="box" size="0.15 0.15 0.21" pos="0 0 -0.21"
          rgba="0.35 0.35 0.38 1"/>

    <body name="cupboard" pos="0 0 0" childclass="cupboard">
      <!-- shelves: half-sizes (0.40, 0.175, 0.01), tops at -0.40, -0.05, 0.30, 0.65;
           front edge y = 0.76, back y = 1.11 -->
      <geom name="shelf_0" size="0.40 0.175 0.01" pos="0 0.935 -0.41"/>
      <geom name="shelf_1" size="0.40 0.175 0.01" pos="0 0.935 -0.06"/>
      <geom name="shelf_2" size="0.40 0.175 0.01" pos="0 0.935 0.29"/>
      <geom name="shelf_3" size="0.40 0.175 0.01" pos="0 0.935 0.64"/>
      <geom name="cupboard_top" size="0.42 0.175 0.01" pos="0 0.935 1.01"/>
      <geom name="cupboard_side_left" size="0.01 0.175 0.72" pos="-0.41 0.935 0.30"/>
      <geom name="cupboard_side_right" size="0.01 0.175 0.72" pos="0.41 0.935 0.30"/>
      <geom name="cupboard_back" size="0.42 0.01 0.72" pos="0 1.12 0.30"/>
    </body>

    <!-- the object: a cylinder standing on the centre shelf, axis 0.05 m behind the front edge -->
    <body name="object" pos="0 0.81 0.45">
      <freejoint name="object_free"/>
      <geom name="object_geom" type="cylinder" size="0.04 0.15" mass="0.25" contype="4"
            conaffinity="3" condim="4" friction="0.2 0.02 0.001" rgba="0.85 0.15 0.12 1"/>
      <site name="object_centre" size="0.005" group="4"/>
    </body>

    <camera name="overview" pos="1.7 -0.9 1.1" xyaxes="0.5 0.866 0 -0.3 0.17 0.94"/>
    <camera name="side" pos="2.2 0.45 0.4" xyaxes="0 1 0 -0.05 0 1" fovy="50"/>
  </worldbody>

  <sensor>
    <jointpos name="q_j1" joint="wam_j1"/>
    <jointpos name="q_j2" joint="wam_j2"/>
    <jointpos name="q_j3" joint="wam_j3"/>
    <jointpos name="q_j4" joint="wam_j4"/>
    <jointpos name="q_j5" joint="wam_j5"/>
    <jointpos name="q_j6" joint="wam_j6"/>
    <jointpos name="q_j7" joint="wam_j7"/>
    <jointvel name="qd_j1" joint="wam_j1"/>
    <jointvel name="qd_j2" joint="wam_j2"/>
    <jointvel name="qd_j3" joint="wam_j3"/>
    <jointvel name="qd_j4" joint="wam_j4"/>
    <jointvel name="qd_j5" joint="wam_j5"/>
    <jointvel name="qd_j6" joint="wam_j6"/>
    <jointvel name="qd_j7" joint="wam_j7"/>
    <jointactuatorfrc name="tau_j1" joint="wam_j1"/>
    <jointactuatorfrc name="tau_j2" joint="wam_j2"/>
    <jointactuatorfrc name="tau_j3" joint="wam_j3"/>
    <jointactuatorfrc name="tau_j4" joint="wam_j4"/>
    <jointactuatorfrc name="tau_j5" joint="wam_j5"/>
    <jointactuatorfrc name="tau_j6" joint="wam_j6"/>
    <jointactuatorfrc name="tau_j7" joint="wam_j7"/>
    <jointpos name="hand_spread" joint="bh_f1_spread"/>
    <jointpos name="hand_f1" joint="bh_f1_prox"/>
    <jointpos name="hand_f2" joint="bh_f2_prox"/>
    <jointpos name="hand_f3" joint="bh_f3_prox"/>
    <framepos name="grasp_pos" objtype="site" objname="grasp_site"/>
    <framepos name="object_pos" objtype="body" objname="object"/>
    <framequat name="object_quat" objtype="body" objname="object"/>
    <contact name="touch_f1" subtree1="bh_f1_prox" body2="object" num="1" data="found force" reduce="netforce"/>
    <contact name="touch_f2" subtree1="bh_f2_prox" body2="object" num="1" data="found force" reduce="netforce"/>
    <contact name="touch_f3" subtree1="bh_f3_prox" body2="object" num="1" data="found force" reduce="netforce"/>
    <contact name="touch_palm" body1="bh_palm" body2="object" num="1" data="found force" reduce="netforce"/>
    <contact name="object_cupboard" body1="object" body2="cupboard" num="1" data="found force" reduce="netforce"/>
  </sensor>
</mujoco>
