"""Networks (generators, critics, losses) for the three completion stages. Arrives with the
completion-network work; nothing here yet."""
