"""What the robot sees: shelf renders as depth layers (``render``), visibility and the simulated
detector (``observe``), a shelf's layer files and pictures (``layers``), the renders stage and its checks.
"""
