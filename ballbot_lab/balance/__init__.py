"""Chapter 5: balancing the simplified ballbot under four modelling paradigms."""
