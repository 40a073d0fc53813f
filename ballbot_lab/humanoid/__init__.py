"""The chapter 3-4 robot: the humanoid model, its constants, physics spec, damage accounting and the
free-fall engine every fall of chapters 3 and 4 runs on."""
