def generate_scenarios(*a, **k): raise NotImplementedError
