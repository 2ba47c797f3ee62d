"""`mecaplan vehicle`: one simulated mecanum AGV that speaks VDA 5050 2.1 over MQTT.

A front end beside service/study: it knows only its broker, its robot file and its map id,
never the HTTP service or stored plans. track.py turns an order's released edges into a timed
reference, orders.py decides what the standard says about an incoming order, drive.py runs the
MuJoCo body under the MPC tracker, agent.py holds the vehicle's state and its MQTT side, and
command.py is the subcommand.
"""
