<?xml version="1.0"?>
<!--
  uavlds_quad: an X-frame quadrotor of the F450 class, written for the uavlds simulation bridge.

  Mass and inertia: JSBSim's shipped F450 (1.4 kg, Ixx = Iyy = 0.019, Izz = 0.0252 kg m^2) plus a
  0.1 kg payload hook. Arm 0.225 m (450 mm motor-to-motor diagonal). Rotors are external forces
  along body -z at each motor, driven by properties; no JSBSim engine/propeller models (they are
  costly and fixed-wing oriented). Per rotor (see sim_bridge/airframe.py, RotorModel):
    normalised speed s follows the ESC command c in [0, 1] with a first-order lag tau = 0.025 s
    thrust  T = T_MAX * s^2,           T_MAX = 7.5 N (thrust-to-weight 2.04)
    torque  Q = K_Q * T (reaction, opposite to the rotor's spin), K_Q = 0.016 m
  Motor order and spin follow ArduPilot's QUAD/X: 1 front-right CCW, 2 back-left CCW,
  3 front-left CW, 4 back-right CW. Drag: quadratic, Cd*A = 0.05 m^2 on airspeed (wind-aware).
-->
<fdm_config name="uavlds_quad" version="2.0" release="BETA">
  <fileheader>
    <author>uavlds sim_bridge</author>
    <description>X quadrotor, F450 class, rotors as property-driven external forces</description>
  </fileheader>

  <metrics>
    <wingarea unit="M2">0.05</wingarea>
    <wingspan unit="M">0.45</wingspan>
    <chord unit="M">0.45</chord>
    <location name="AERORP" unit="M"><x>0</x><y>0</y><z>0</z></location>
    <location name="EYEPOINT" unit="M"><x>0</x><y>0</y><z>0</z></location>
    <location name="VRP" unit="M"><x>0</x><y>0</y><z>0</z></location>
  </metrics>

  <mass_balance>
    <emptywt unit="KG">1.5</emptywt>
    <location name="CG" unit="M"><x>0</x><y>0</y><z>0</z></location>
    <ixx unit="KG*M2">0.0190</ixx>
    <iyy unit="KG*M2">0.0190</iyy>
    <izz unit="KG*M2">0.0252</izz>
  </mass_balance>

  <ground_reactions>
    <!-- Four skids 0.12 m below the CG (JSBSim body x aft, y right, z up in structural frame). -->
    <contact type="STRUCTURE" name="leg_fr">
      <location unit="M"><x>-0.12</x><y>0.12</y><z>-0.12</z></location>
      <static_friction>0.8</static_friction><dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">1500</spring_coeff><damping_coeff unit="N/M/SEC">60</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="leg_fl">
      <location unit="M"><x>-0.12</x><y>-0.12</y><z>-0.12</z></location>
      <static_friction>0.8</static_friction><dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">1500</spring_coeff><damping_coeff unit="N/M/SEC">60</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="leg_br">
      <location unit="M"><x>0.12</x><y>0.12</y><z>-0.12</z></location>
      <static_friction>0.8</static_friction><dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">1500</spring_coeff><damping_coeff unit="N/M/SEC">60</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="leg_bl">
      <location unit="M"><x>0.12</x><y>-0.12</y><z>-0.12</z></location>
      <static_friction>0.8</static_friction><dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">1500</spring_coeff><damping_coeff unit="N/M/SEC">60</damping_coeff>
    </contact>
  </ground_reactions>

  <external_reactions>
    <!-- Structural frame: x aft, y right, z up (inches by default; metres here). -->
    <force name="rotor1" frame="BODY" unit="LBS">
      <location unit="M"><x>-0.159</x><y>0.159</y><z>0.02</z></location>
      <direction><x>0</x><y>0</y><z>-1</z></direction>
    </force>
    <force name="rotor2" frame="BODY" unit="LBS">
      <location unit="M"><x>0.159</x><y>-0.159</y><z>0.02</z></location>
      <direction><x>0</x><y>0</y><z>-1</z></direction>
    </force>
    <force name="rotor3" frame="BODY" unit="LBS">
      <location unit="M"><x>-0.159</x><y>-0.159</y><z>0.02</z></location>
      <direction><x>0</x><y>0</y><z>-1</z></direction>
    </force>
    <force name="rotor4" frame="BODY" unit="LBS">
      <location unit="M"><x>0.159</x><y>0.159</y><z>0.02</z></location>
      <direction><x>0</x><y>0</y><z>-1</z></direction>
    </force>
    <moment name="rotor_yaw" frame="BODY" unit="LBSFT">
      <direction><x>0</x><y>0</y><z>1</z></direction>
    </moment>
  </external_reactions>

  <!--
    Rate loop and motor mix (the innermost stages of the cascaded controller in airframe.py), run
    by JSBSim at the physics rate: per rotor i,
      T_i = thrust_cmd / 4 + s_roll,i * k_roll * (p_cmd - p) + s_pitch,i * k_pitch * (q_cmd - q)
            + s_yaw,i * k_yaw * clip(r_cmd - r, -1, 1)
      ESC command c_i = sqrt(clip(T_i / T_MAX, 0, 1))   (thrust linearisation; T = T_MAX s^2)
    with signs roll (-,+,+,-), pitch (+,-,+,-), yaw (+,+,-,-) for rotors 1..4. The gains
    (fcs/mix-*-n-per-rps, newtons per rad/s of rate error) are written by airframe.py.
    fcs/mix-engage = 0 bypasses the mix: the ESCs then follow fcs/esc-cmd[i] (ArduPilot SITL's
    JSON backend drives them from its PWM outputs).
    Motors: normalised speed s_i follows the ESC input with a 25 ms lag; T_i = T_MAX s_i^2;
    reaction torque Q = K_Q (T_1 + T_2 - T_3 - T_4) about body z (down), K_Q = 0.016 m.
  -->
  <system name="rate_loop_mix_rotors">
    <property value="0">fcs/esc-cmd[0]</property>
    <property value="0">fcs/esc-cmd[1]</property>
    <property value="0">fcs/esc-cmd[2]</property>
    <property value="0">fcs/esc-cmd[3]</property>
    <property value="1">fcs/mix-engage</property>
    <property value="0">fcs/thrust-cmd-n</property>
    <property value="0">fcs/rate-cmd-p-rps</property>
    <property value="0">fcs/rate-cmd-q-rps</property>
    <property value="0">fcs/rate-cmd-r-rps</property>
    <property value="0">fcs/mix-roll-n-per-rps</property>
    <property value="0">fcs/mix-pitch-n-per-rps</property>
    <property value="0">fcs/mix-yaw-n-per-rps</property>
    <property value="7.5">fcs/rotor-max-thrust-n</property>
    <property value="0.016">fcs/rotor-torque-coeff-m</property>
    <channel name="rate_loop">
      <summer name="fcs/rate-err-p-rps"><input>fcs/rate-cmd-p-rps</input><input>-velocities/p-rad_sec</input></summer>
      <summer name="fcs/rate-err-q-rps"><input>fcs/rate-cmd-q-rps</input><input>-velocities/q-rad_sec</input></summer>
      <summer name="fcs/rate-err-r-rps"><input>fcs/rate-cmd-r-rps</input><input>-velocities/r-rad_sec</input><clipto><min>-1</min><max>1</max></clipto></summer>
    </channel>
    <channel name="mix">
      <fcs_function name="fcs/mix-thrust-n[0]"><function><sum>
        <quotient><property>fcs/thrust-cmd-n</property><value>4</value></quotient>
        <product><value>-1</value><property>fcs/mix-roll-n-per-rps</property><property>fcs/rate-err-p-rps</property></product>
        <product><property>fcs/mix-pitch-n-per-rps</property><property>fcs/rate-err-q-rps</property></product>
        <product><property>fcs/mix-yaw-n-per-rps</property><property>fcs/rate-err-r-rps</property></product>
      </sum></function></fcs_function>
      <fcs_function name="fcs/mix-thrust-n[1]"><function><sum>
        <quotient><property>fcs/thrust-cmd-n</property><value>4</value></quotient>
        <product><property>fcs/mix-roll-n-per-rps</property><property>fcs/rate-err-p-rps</property></product>
        <product><value>-1</value><property>fcs/mix-pitch-n-per-rps</property><property>fcs/rate-err-q-rps</property></product>
        <product><property>fcs/mix-yaw-n-per-rps</property><property>fcs/rate-err-r-rps</property></product>
      </sum></function></fcs_function>
      <fcs_function name="fcs/mix-thrust-n[2]"><function><sum>
        <quotient><property>fcs/thrust-cmd-n</property><value>4</value></quotient>
        <product><property>fcs/mix-roll-n-per-rps</property><property>fcs/rate-err-p-rps</property></product>
        <product><property>fcs/mix-pitch-n-per-rps</property><property>fcs/rate-err-q-rps</property></product>
        <product><value>-1</value><property>fcs/mix-yaw-n-per-rps</property><property>fcs/rate-err-r-rps</property></product>
      </sum></function></fcs_function>
      <fcs_function name="fcs/mix-thrust-n[3]"><function><sum>
        <quotient><property>fcs/thrust-cmd-n</property><value>4</value></quotient>
        <product><value>-1</value><property>fcs/mix-roll-n-per-rps</property><property>fcs/rate-err-p-rps</property></product>
        <product><value>-1</value><property>fcs/mix-pitch-n-per-rps</property><property>fcs/rate-err-q-rps</property></product>
        <product><value>-1</value><property>fcs/mix-yaw-n-per-rps</property><property>fcs/rate-err-r-rps</property></product>
      </sum></function></fcs_function>
      <fcs_function name="fcs/mix-esc[0]"><function><pow><max><value>0</value><min><value>1</value>
        <quotient><property>fcs/mix-thrust-n[0]</property><property>fcs/rotor-max-thrust-n</property></quotient></min></max><value>0.5</value></pow></function></fcs_function>
      <fcs_function name="fcs/mix-esc[1]"><function><pow><max><value>0</value><min><value>1</value>
        <quotient><property>fcs/mix-thrust-n[1]</property><property>fcs/rotor-max-thrust-n</property></quotient></min></max><value>0.5</value></pow></function></fcs_function>
      <fcs_function name="fcs/mix-esc[2]"><function><pow><max><value>0</value><min><value>1</value>
        <quotient><property>fcs/mix-thrust-n[2]</property><property>fcs/rotor-max-thrust-n</property></quotient></min></max><value>0.5</value></pow></function></fcs_function>
      <fcs_function name="fcs/mix-esc[3]"><function><pow><max><value>0</value><min><value>1</value>
        <quotient><property>fcs/mix-thrust-n[3]</property><property>fcs/rotor-max-thrust-n</property></quotient></min></max><value>0.5</value></pow></function></fcs_function>
    </channel>
    <channel name="motors">
      <switch name="fcs/motor-input[0]">
        <default value="fcs/esc-cmd[0]"/>
        <test value="fcs/mix-esc[0]">fcs/mix-engage GT 0.5</test>
      </switch>
      <switch name="fcs/motor-input[1]">
        <default value="fcs/esc-cmd[1]"/>
        <test value="fcs/mix-esc[1]">fcs/mix-engage GT 0.5</test>
      </switch>
      <switch name="fcs/motor-input[2]">
        <default value="fcs/esc-cmd[2]"/>
        <test value="fcs/mix-esc[2]">fcs/mix-engage GT 0.5</test>
      </switch>
      <switch name="fcs/motor-input[3]">
        <default value="fcs/esc-cmd[3]"/>
        <test value="fcs/mix-esc[3]">fcs/mix-engage GT 0.5</test>
      </switch>
      <lag_filter name="fcs/rotor-speed-norm[0]"><input>fcs/motor-input[0]</input><c1>40</c1><clipto><min>0</min><max>1</max></clipto></lag_filter>
      <fcs_function name="fcs/rotor-thrust-n[0]"><function><product><property>fcs/rotor-max-thrust-n</property><property>fcs/rotor-speed-norm[0]</property><property>fcs/rotor-speed-norm[0]</property></product></function></fcs_function>
      <fcs_function name="fcs/rotor-thrust-lbf[0]"><function><product><value>0.2248089</value><property>fcs/rotor-thrust-n[0]</property></product></function><output>external_reactions/rotor1/magnitude</output></fcs_function>
      <lag_filter name="fcs/rotor-speed-norm[1]"><input>fcs/motor-input[1]</input><c1>40</c1><clipto><min>0</min><max>1</max></clipto></lag_filter>
      <fcs_function name="fcs/rotor-thrust-n[1]"><function><product><property>fcs/rotor-max-thrust-n</property><property>fcs/rotor-speed-norm[1]</property><property>fcs/rotor-speed-norm[1]</property></product></function></fcs_function>
      <fcs_function name="fcs/rotor-thrust-lbf[1]"><function><product><value>0.2248089</value><property>fcs/rotor-thrust-n[1]</property></product></function><output>external_reactions/rotor2/magnitude</output></fcs_function>
      <lag_filter name="fcs/rotor-speed-norm[2]"><input>fcs/motor-input[2]</input><c1>40</c1><clipto><min>0</min><max>1</max></clipto></lag_filter>
      <fcs_function name="fcs/rotor-thrust-n[2]"><function><product><property>fcs/rotor-max-thrust-n</property><property>fcs/rotor-speed-norm[2]</property><property>fcs/rotor-speed-norm[2]</property></product></function></fcs_function>
      <fcs_function name="fcs/rotor-thrust-lbf[2]"><function><product><value>0.2248089</value><property>fcs/rotor-thrust-n[2]</property></product></function><output>external_reactions/rotor3/magnitude</output></fcs_function>
      <lag_filter name="fcs/rotor-speed-norm[3]"><input>fcs/motor-input[3]</input><c1>40</c1><clipto><min>0</min><max>1</max></clipto></lag_filter>
      <fcs_function name="fcs/rotor-thrust-n[3]"><function><product><property>fcs/rotor-max-thrust-n</property><property>fcs/rotor-speed-norm[3]</property><property>fcs/rotor-speed-norm[3]</property></product></function></fcs_function>
      <fcs_function name="fcs/rotor-thrust-lbf[3]"><function><product><value>0.2248089</value><property>fcs/rotor-thrust-n[3]</property></product></function><output>external_reactions/rotor4/magnitude</output></fcs_function>
      <!-- N m -> lbf ft: 0.7375621 -->
      <fcs_function name="fcs/rotor-yaw-moment-lbsft"><function><product><value>0.7375621</value>
        <property>fcs/rotor-torque-coeff-m</property>
        <difference><sum><property>fcs/rotor-thrust-n[0]</property><property>fcs/rotor-thrust-n[1]</property></sum>
          <sum><property>fcs/rotor-thrust-n[2]</property><property>fcs/rotor-thrust-n[3]</property></sum></difference>
      </product></function><output>external_reactions/rotor_yaw/magnitude-lbsft</output></fcs_function>
    </channel>
  </system>

  <propulsion/>

  <aerodynamics>
    <!-- Quadratic drag on airspeed: qbar * S * CD with S = 0.05 m^2, CD = 1. -->
    <axis name="DRAG">
      <function name="aero/force/drag">
        <product><property>aero/qbar-psf</property><property>metrics/Sw-sqft</property><value>1.0</value></product>
      </function>
    </axis>
    <!-- No aerodynamic moments; declared so that JSBSim knows the moment axes (body). -->
    <axis name="ROLL"><function name="aero/moment/roll"><value>0</value></function></axis>
  </aerodynamics>
</fdm_config>
