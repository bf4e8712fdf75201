# The lab (lab.yaml) seen by a Hokuyo UTM-30LX-class laser: 1081 beams over
# 270° (0.25° apart), 40 Hz, 30 m. Issue 15's live goal is stated for this
# class of sensor: three times the beams and 3.3 times the rate of lab.yaml's
# laser, so about ten times the readings per second. At 40 Hz the robot moves
# a quarter as far between scans as at 12 Hz.
extends: lab
name: lab_utm30
description: |
  The lab, seen by a 1081-beam, 270°, 40 Hz laser (Hokuyo UTM-30LX class).
laser:
  beams: 1081
  rate_hz: 40
  max_range_m: 30
