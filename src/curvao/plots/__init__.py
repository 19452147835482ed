"""The paper's figures, drawn from the stores."""
