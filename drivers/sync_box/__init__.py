"""Serial sync box (Arduino firmware in ``firmware/``): trigger and flash-sync time stamps."""
