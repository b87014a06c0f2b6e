"""placeholder, replaced below"""
def run(*a, **k):
    raise NotImplementedError
class RunResult: ...
