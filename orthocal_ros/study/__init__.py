"""The paper-reproduction study: Monte Carlo E (sec. 4), section-5 experiment and flatness."""
