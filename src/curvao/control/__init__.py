"""Control: interaction and command matrices, the bank, the loop, the defocus controller."""
