import sys
def main(argv=None):
    from avis.plant import hello
    print(hello())
    return 0
