"""Running formation missions on robots: the control cycle over the driver (`runner`)."""
