def main(): print('node')
