"""Chapter 5: balancing the simplified ballbot under five modelling paradigms."""
