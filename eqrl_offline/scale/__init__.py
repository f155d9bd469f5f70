"""Scale-out engines (Ray) for score and eval."""
